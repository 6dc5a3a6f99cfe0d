# Thesis Table 5.4 and Figs. 5.12-5.13 (section 5.4): control energy E = sum i^2 dt over
# the whole run (eq. 5.1), feedback against feedback + feedforward, on the actuator: sines
# of 0.22 and 0.1 mm, the 0.2 mm slope (Fig. 5.12) and steps of 0.2 and 0.1 mm
# (Fig. 5.13); K = 1e7, the KP model of Fig. 4.8 in the feedforward. The same spec as the
# simulated experiments/thesis/table5_4_energy.yaml (50 s runs, MSE over [46, 48] s), named
# apart so that the report puts the hardware rows beside the simulated ones. On the
# hardware backend the error signal is the laser reading y_meas.
schema_version: 1
name: table5_4_energy_hw
kind: tracking
description: Thesis Table 5.4 / Figs. 5.12-5.13 on hardware, energy per technique.
seed: 0
sim: {fs: 2000.0, duration: 50.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/laser.yaml}
controller:
  include: controller/thesis_pi.yaml
  feedforward:
    K: 1.0e7
    model: {include: hysteresis/actuator_kp3.yaml}
reference: {include: references/sine_0_22mm.yaml}
window: [46.0, 48.0]
grid:
  controller.mode: [feedback, both]
  reference:
    - include: references/sine_0_22mm.yaml
    - include: references/sine_0_1mm.yaml
    - include: references/slope_0_2mm.yaml
    - include: references/step_0_2mm.yaml
    - include: references/step_0_1mm.yaml
