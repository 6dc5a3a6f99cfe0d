# Table 5.1's procedure on the actuator itself (issue 14): the staircase hysteresis of
# Appendix B.2 behind normalised G, the 2 ms delay and the laser sensor (8 um noise, 10 Hz
# filter), identified ONLINE for 30 s through that path, then the identified model is the
# feedforward (mode both, K = 1e6, the thesis's PI) tracking the Table 5.3 sines and the
# Fig. 5.9 steps for 20 s, MSE over [46, 48] s. Three models per reference (the grid):
#   offline  - refined NNLS (fixed) on the same 30 s, the best offline fit msmctl has
#   online   - the online recursive NNLS (method rls, refined online), fixed after 30 s
#   adaptive - the same identifier adapting during control: it learns from the control run
#              (whitened rows, msmctl.kinds.adaptive) and hands its weights to the
#              feedforward every second, only where they predicted the last second's
#              measurement better than those in use, and never while the reference is held
#              (a step after its edge: there the PI's integral removes the model's error);
#              each hand-over goes in use 10 ms after its point (adapt_delay), so on
#              hardware the host never waits for the identifier's decision
# The report's "Adaptive compensation of the actuator" table gives the tracking RMSE per
# reference and model and adaptive - online. Measured (RMSE against the true displacement,
# [46, 48] s): see README, "Adaptive compensation of the actuator".
schema_version: 1
name: adaptive_actuator
kind: identification
description: Adaptive compensation of the actuator (Table 5.1's procedure through the sensor).
seed: 14
sim:
  fs: 2000.0
  duration: 50.0
model:
  include: hysteresis/actuator_piecewise.yaml
plant:
  dynamics: {num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002, normalise: true}
sensor:
  include: sensor/laser.yaml
identifier: &online
  method: rls
  label: online
  mesh: {n: 35, lo: 0.001, hi: 4.99}
  refine: 4
  refine_after: 15.0            # s
  prefilter: sensor             # whitened rows (as fig4_8_online.yaml)
  cd_steps: 2
  duration: 30.0                # identification phase (s)
  adaptive: false
excitation:
  - {type: smoothed_random, label: smoothed_random, low: 0.0, high: 5.0, hold: 0.5,
     cutoff_hz: 2.0, units: A}
control:
  controller: {include: controller/thesis_pi.yaml}   # mode both, K = 1e6
  reference: {include: references/sine_0_22mm.yaml}
  window: [46.0, 48.0]
validation: {duration: 20.0, seed: 12345}
grid:
  identifier:
    - {method: nnls, label: offline, mesh: {n: 35, lo: 0.001, hi: 4.99}, refine: 8, step: 20,
       duration: 30.0}
    - *online
    - {<<: *online, label: adaptive, adaptive: true, adapt_every: 1.0, adapt_delay: 0.01}
  control.reference:
    - include: references/sine_0_22mm.yaml
    - include: references/sine_0_1mm.yaml
    - include: references/step_0_2mm.yaml
    - include: references/step_0_1mm.yaml
