# Thesis Fig. 5.11 (section 5.4): feedback, feedforward and both on the actuator, sines of
# 0.22 and 0.1 mm, K = 1e7 (Fig. 5.10's choice), the KP model of Fig. 4.8 in the
# feedforward. The thesis finds both best and drops feedforward alone afterwards. On the
# hardware backend the error signal is the laser reading y_meas. msmctl chose 20 s runs
# (the thesis gives no length), MSE over [16, 18] s.
schema_version: 1
name: fig5_11_sines_hw
kind: tracking
description: Thesis Fig. 5.11 on hardware, the three techniques on sines.
seed: 0
sim: {fs: 2000.0, duration: 20.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/laser.yaml}
controller:
  include: controller/thesis_pi.yaml
  feedforward:
    K: 1.0e7
    model: {include: hysteresis/actuator_kp3.yaml}
reference: {include: references/sine_0_22mm.yaml}
window: [16.0, 18.0]
grid:
  controller.mode: [feedback, feedforward, both]
  reference:
    - include: references/sine_0_22mm.yaml
    - include: references/sine_0_1mm.yaml
