# The actuator's measured three-step hysteresis (thesis Appendix B.2); thresholds in A,
# levels in m (68/142/220 um rising, 70/144/220 um falling).
type: piecewise
rise_thresholds: [2.1, 2.16, 3.45, 3.5, 4.68, 4.77]
rise_levels: [6.8e-5, 1.42e-4, 2.2e-4]
fall_thresholds: [0.5, 0.55, 1.74, 1.8, 3.13, 3.18]
fall_levels: [7.0e-5, 1.44e-4, 2.2e-4]
