# Thesis Table 5.3 and Fig. 5.7 (section 5.3): feedback, feedforward and both on the
# simulated actuator (staircase hysteresis + normalised G + 2 ms delay), K = 1e6, sines of
# 0.22 mm and 0.1 mm (0..0.22 mm and 0..0.1 mm, 0.5 Hz: the thesis gives no frequency), MSE
# over [46, 48] s of 50 s runs. Noise-free sensor with the 10 Hz filter.
schema_version: 1
name: table5_3_tracking
kind: tracking
description: Thesis Table 5.3 / Fig. 5.7, MSE per technique and sine reference.
seed: 0
sim: {fs: 2000.0, duration: 50.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {include: references/sine_0_22mm.yaml}
window: [46.0, 48.0]
grid:
  controller.mode: [feedback, feedforward, both]
  reference:
    - include: references/sine_0_22mm.yaml
    - include: references/sine_0_1mm.yaml
