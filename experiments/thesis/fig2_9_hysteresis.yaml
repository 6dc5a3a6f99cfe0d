# Thesis Fig. 2.9 (section 2.3): a 20x20 Preisach mesh (L = 210 relays, random density,
# thresholds 0.001..4.99 A) driven by four inputs at 2 kHz. The thesis states neither the
# inputs' frequencies nor the run length: msmctl uses 1 Hz inputs over 0..5 A for 10 s
# (the product of sines has a 0.1 Hz envelope, so one full envelope period).
schema_version: 1
name: fig2_9_hysteresis
kind: hysteresis
description: Thesis Fig. 2.9, response of a 210-relay Preisach model to four inputs.
seed: 0
sim:
  fs: 2000.0
  duration: 10.0
model:
  include: hysteresis/thesis_mesh35.yaml
  n: 20
input:
  include: signals/sine_0_5A.yaml
grid:
  input:
    - include: signals/sine_0_5A.yaml              # (a) sinusoidal input
    - include: signals/increasing_sine_0_5A.yaml   # (b) increasing sinusoidal input
    - include: signals/product_sine_0_5A.yaml      # (c) product of sinusoidal inputs
    - include: signals/random_sine_0_5A.yaml       # (d) sine with random amplitude
