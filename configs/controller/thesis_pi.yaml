# PI by Bode synthesis (eq. 3.2) at w_a = 31.4 rad/s with an 80 deg phase margin (the thesis
# gets R(s) = 11279 + 306138/s, eq. 3.3), plus the inversion-free feedforward (eq. 3.4)
# with K = 1e6 (section 5.3).
mode: both
pi:
  bandwidth: 31.4
  phase_margin_deg: 80.0
feedforward:
  K: 1.0e6
  substeps: 1
