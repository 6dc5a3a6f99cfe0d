# Thesis Table 5.2 and Figs. 5.5-5.6 (section 5.2): tuning the feedforward gain K on the
# simulated actuator (staircase hysteresis of Appendix B.2 + normalised G + 2 ms delay), the
# feedforward using the same staircase model; feedforward alone (Fig. 5.5) and with the PI
# (Fig. 5.6, Table 5.2). MSE over [46, 48] s of 50 s runs. The thesis does not name the
# reference: msmctl uses the 0.22 mm sine of Table 5.3 (0.5 Hz). Noise-free sensor with the
# 10 Hz filter (the thesis's simulation mentions no noise). K in {1e6, 3e6, 1e7}: at 2 kHz the
# feedforward's loop gain K*Ts*slope passes its stability limit (2) near K = 2.6e6 on the
# staircase's steepest ramp, so 3e6 and 1e7 are flagged (the thesis saw oscillations at 1e7).
schema_version: 1
name: table5_2_tuning
kind: tracking
description: Thesis Table 5.2 / Figs. 5.5-5.6, MSE against the feedforward gain K.
seed: 0
sim: {fs: 2000.0, duration: 50.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {include: references/sine_0_22mm.yaml}
window: [46.0, 48.0]
grid:
  controller.mode: [feedforward, both]
  controller.feedforward.K: [1.0e6, 3.0e6, 1.0e7]
