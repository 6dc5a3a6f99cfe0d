# Thesis Table 5.4 (section 5.4): control energy E = sum i^2 dt over the whole run (eq. 5.1),
# feedback against feedback + feedforward, for sines of 0.22 and 0.1 mm, a 0.2 mm slope and
# steps of 0.2 and 0.1 mm. The thesis measured this on the real actuator with the KP model
# of Fig. 4.8 in the feedforward and K = 1e7; msmctl runs it on the simulated actuator
# (staircase + normalised G) with the 8 um laser noise, the three-operator KP model in the
# feedforward, and K = 1e7 (flagged: beyond the discrete feedforward's stability limit, as
# the thesis's hardware runs were). 50 s runs.
schema_version: 1
name: table5_4_energy
kind: tracking
description: Thesis Table 5.4, control energy per technique and reference.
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
