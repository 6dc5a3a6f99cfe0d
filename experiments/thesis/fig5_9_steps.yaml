# Thesis Fig. 5.9 (section 5.3): steps of 0.2 and 0.1 mm at t = 1 s tracked by feedback,
# feedforward and both, K = 1e6, on the simulated actuator, noise-free sensor. The thesis
# saw a limit cycle from the PI's contribution: compare u_fb and x in the run files.
schema_version: 1
name: fig5_9_steps
kind: tracking
description: Thesis Fig. 5.9, step references.
seed: 0
sim: {fs: 2000.0, duration: 50.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {include: references/step_0_2mm.yaml}
window: [46.0, 48.0]
grid:
  controller.mode: [feedback, feedforward, both]
  reference:
    - include: references/step_0_2mm.yaml
    - include: references/step_0_1mm.yaml
