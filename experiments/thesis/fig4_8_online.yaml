# Thesis Fig. 4.8/4.9 (section 4.3), the open problem: identify the actuator's staircase
# ONLINE through normalised G + 2 ms delay + 8 um laser noise + 10 Hz filter F. Same plant,
# sensor, excitation and validation as fig4_8_actuator.yaml; the identifier is the online
# recursive NNLS on the measurement's level (RecursiveNNLSIdentifier, method rls): causal,
# one update per sample, bounded cost per sample. Refinement: after 20 s the relays of the
# n = 35 mesh that carry more than 1 % of the weight are refined 4x (the finer mesh's relay
# states are tracked from the start), and the normal equations restart on that set.
# The rows are whitened (prefilter: sensor): F's denominator makes the sensor noise in each
# row white and a sum over the row's 10 samples keeps every sample's noise, so the path's
# memory is G's ~40 ms instead of F's ~0.27 s and a row's transients are few.
# Its validation error (val_rmse_m) and relay count (n_relays) are in the report's table
# of this experiment, tables/runs_fig4_8_online.csv (msmctl report); the offline NNLS on
# the n = 35 mesh, the bound an unrefined online fit approaches, in runs_fig4_8_actuator.csv.
schema_version: 1
name: fig4_8_online
kind: identification
description: Thesis Fig. 4.8, online identification of the actuator through the sensor.
seed: 3
sim:
  fs: 2000.0
  duration: 120.0
model:
  include: hysteresis/actuator_piecewise.yaml
plant:
  dynamics: {num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002, normalise: true}
sensor:
  include: sensor/laser.yaml
identifier:
  method: rls
  mesh: {n: 35, lo: 0.001, hi: 4.99}
  step: 10                      # every 10th sample is a row of the normal equations
  prefilter: sensor             # rows whitened (F's denominator) and summed over 10 samples
  cd_steps: 2                   # coordinate-descent steps per sample
  refine: 4                     # online refinement: 4x finer around the weighted relays
  refine_after: 20.0            # s
excitation:
  - {type: triangle, label: triangle, amplitude: 2.5, offset: 2.5, frequency: 0.1,
     phase: -1.5707963267948966, units: A, clip: [0.0, 5.0]}
  - {type: smoothed_random, label: smoothed_random, low: 0.0, high: 5.0, hold: 1.0,
     cutoff_hz: 1.0, units: A}
validation: {duration: 20.0, seed: 12345}
