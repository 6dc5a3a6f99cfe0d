# Thesis Table 5.1 (section 5.1): 30 s of online identification with a random input on a
# smooth (gaussian-density) Preisach plant, then tracking with the identified model as the
# feedforward (K in 1e2..1e7), MSE (m^2) over [46, 48] s of a 50 s run. adaptive: true keeps the
# identifier running during control (msmctl.identification.recursive.ident_step inside msmctl.blocks.loop.simulate).
schema_version: 1
name: table5_1_adaptive
kind: identification
description: Thesis Table 5.1, adaptive feedforward after 30 s of online identification.
seed: 5
sim:
  fs: 2000.0
  duration: 50.0
model:                          # smooth plant: 0..0.22 mm (output = 1.1e-4 (1 + sum w gamma))
  include: hysteresis/thesis_mesh35.yaml
  density: gaussian
  scale: 1.1e-4
  offset: 1.1e-4
plant:
  dynamics: null
sensor:
  include: sensor/ideal.yaml
  filter_hz: null
identifier:
  method: recursive
  mesh: {n: 35, lo: 0.001, hi: 4.99}
  initial_weight: 1.0e-9
  duration: 30.0                # identification phase (s)
  adaptive: false               # true: keep adapting while the controller runs
excitation:
  - {type: smoothed_random, label: smoothed_random, low: 0.0, high: 5.0, hold: 0.25,
     cutoff_hz: 4.0, units: A}
control:                        # second phase, run by msmctl/loop.py
  controller: {mode: feedforward, feedforward: {K: 1000.0}}
  reference: {include: references/sine_0_22mm.yaml}   # metres, 0.5 Hz
  window: [46.0, 48.0]
validation: {duration: 20.0, seed: 12345}
# The thesis's K (1e2 .. 1e7) acts on a unit-scale model (weights summing to 1). Here the
# model is in metres (scale 1.1e-4 m per unit), so the same feedforward loop -- the same
# K*h*slope per sample -- needs K / 1.1e-4: the grid below is the thesis's K divided by
# 1.1e-4 (A per m per s). K_thesis = 1e3 is 9.09e6 here.
grid:
  control.controller.feedforward.K: [9.090909e5, 9.090909e6, 9.090909e7, 9.090909e8,
                                     9.090909e10]
  identifier.adaptive: [false, true]  # true: the identifier keeps adapting during control
