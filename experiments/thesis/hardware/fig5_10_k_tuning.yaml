# Thesis Fig. 5.10 (section 5.4): tuning the feedforward gain K on the actuator, feedback +
# feedforward (mode both), the KP model of Fig. 4.8 in the feedforward and the PI of
# eq. 3.3, sines of 0.22 and 0.1 mm. The thesis finds K hardly matters on the large sine
# and K = 1e7 best on the small one. On the hardware backend (a real rig, or the emulator
# that `msmctl reproduce --backend udp` starts): the laser reading y_meas is the error
# signal (the true displacement is unknown), through the 8 um laser noise. msmctl chose
# 20 s runs (the thesis gives no length) with the MSE over [16, 18] s.
schema_version: 1
name: fig5_10_k_tuning_hw
kind: tracking
description: Thesis Fig. 5.10 on hardware, MSE against K with feedback + feedforward.
seed: 0
sim: {fs: 2000.0, duration: 20.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/laser.yaml}
controller:
  include: controller/thesis_pi.yaml
  mode: both
  feedforward:
    K: 1.0e7
    model: {include: hysteresis/actuator_kp3.yaml}
reference: {include: references/sine_0_22mm.yaml}
window: [16.0, 18.0]
grid:
  controller.feedforward.K: [1.0e5, 1.0e6, 1.0e7]
  reference:
    - include: references/sine_0_22mm.yaml
    - include: references/sine_0_1mm.yaml
