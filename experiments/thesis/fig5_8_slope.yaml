# Thesis Fig. 5.8 (section 5.3): the 0.2 mm slope (0 to 0.2 mm over 50 s) tracked by
# feedback, feedforward and both, K = 1e6, on the simulated actuator, noise-free sensor.
schema_version: 1
name: fig5_8_slope
kind: tracking
description: Thesis Fig. 5.8, slope reference.
seed: 0
sim: {fs: 2000.0, duration: 50.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {include: references/slope_0_2mm.yaml}
window: [46.0, 48.0]
grid:
  controller.mode: [feedback, feedforward, both]
