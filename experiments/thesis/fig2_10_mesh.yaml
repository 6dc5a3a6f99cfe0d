# Thesis Fig. 2.10 (section 2.3): the effect of the Preisach plane's discretisation,
# meshes N = 20, 30, 35, 40 (L = 210, 465, 630, 820 relays), random density, on one input.
# The thesis does not state the input: msmctl uses the 1 Hz increasing-amplitude sine over
# 0..5 A for 5 s, whose nested loops show the coarse meshes' staircase.
schema_version: 1
name: fig2_10_mesh
kind: hysteresis
description: Thesis Fig. 2.10, Preisach meshes 20, 30, 35, 40 on the same input.
seed: 0
sim:
  fs: 2000.0
  duration: 5.0
model:
  include: hysteresis/thesis_mesh35.yaml
input:
  include: signals/increasing_sine_0_5A.yaml
grid:
  model.n: [20, 30, 35, 40]
