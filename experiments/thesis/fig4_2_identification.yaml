# Thesis Fig. 4.2-4.7 (section 4.2): online recursive identification of a known random
# 35x35 Preisach model (L = 630 relays, 2 kHz, initial weights 1e-9), noise-free, no
# dynamics. Excitations: a 1 Hz sine sweeping 0..5 A (30 s), the same sine followed by 30 s
# of random-amplitude sine with non-zero mean, and an increasing-amplitude sine.
# Validation: a held-out input (random-amplitude sine + smoothed random levels) inside the
# excitation's range; val_nrmse = RMSE / peak-to-peak of the true output H(u).
# Kind `identification` (wired into msmctl/config.py by the runner's author; keys below).
schema_version: 1
name: fig4_2_identification
kind: identification
description: Thesis Fig. 4.2, recursive identification of a random 630-relay Preisach model.
seed: 1
sim:
  fs: 2000.0
  duration: 30.0
model:                          # the true hysteresis
  include: hysteresis/thesis_mesh35.yaml
plant:
  dynamics: null                # identification on H(u) itself
sensor:
  include: sensor/ideal.yaml
  filter_hz: null
identifier:
  method: recursive             # recursive | recursive_unfiltered | nnls | kp
  mesh: {n: 35, lo: 0.001, hi: 4.99}
  initial_weight: 1.0e-9
  gain: 1.0
  offset_gain: 1.0e-3
excitation:                     # segments, concatenated; each lasts sim.duration
  - {type: sine, label: sine, amplitude: 2.5, offset: 2.5, frequency: 1.0,
     phase: -1.5707963267948966, units: A}
validation: {duration: 20.0, seed: 12345}
grid:
  excitation:
    - - {type: sine, label: sine, amplitude: 2.5, offset: 2.5, frequency: 1.0,
         phase: -1.5707963267948966, units: A}
    - - {type: sine, label: sine, amplitude: 2.5, offset: 2.5, frequency: 1.0,
         phase: -1.5707963267948966, units: A}
      - {type: random_sine, label: random_sine, amplitude_min: 0.2, amplitude_max: 2.4,
         offset: 2.5, frequency: 1.0, units: A, clip: [0.0, 5.0]}
    - - {type: increasing_sine, label: increasing_sine, amplitude_start: 0.25,
         amplitude_end: 2.5, offset: 2.5, frequency: 1.0, phase: -1.5707963267948966,
         units: A, clip: [0.0, 5.0]}
