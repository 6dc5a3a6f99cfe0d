# Thesis Fig. 5.4 (section 5.1): the adaptive system of Table 5.1 with K = 1e3, feedforward
# alone against feedforward + the PI: "the PI regulator has a negative effect on the control
# loop" (in simulation; on hardware a feedback loop is kept to correct identification
# errors). msmctl runs Table 5.1's set-up unchanged (the smooth gaussian-density plant in
# metres, 30 s of online identification with the random input, then tracking of the
# 0.22 mm sine, MSE over [46, 48] s of 50 s), with the identifier adapting during control
# (the "adaptive system") and the thesis's K = 1e3 read as Table 5.1's spec reads it:
# K / 1.1e-4 = 9.09e6 A/(m s) on the metre-scale model. The control plant is the
# hysteresis alone (plant.dynamics null, one sample of delay) and the sensor noise-free and
# unfiltered, as in Table 5.1. The PI is eq. 3.3's R(s) = 11279 + 306138/s, given as gains:
# the Bode design of controller/thesis_pi.yaml (80 deg at 31.4 rad/s) needs the 10 Hz filter
# in its loop, and without it msmctl refuses it (the rest of the loop has only -6 deg
# there, so the phase margin cannot fall below 84 deg).
# Measured (about 2 s for both runs; 12 s more the first time, to compile): reproduced in
# sign, but small. Over [46, 48] s the MSE is 7.86e-12 m^2 with the feedforward alone and
# 8.30e-12 m^2 with the PI (+5.5 %; RMS 2.80 against 2.88 um), and the PI is worse in
# every 2 s window from 32 s to 50 s (+1 % to +5.5 %). Its current is small (std 0.036 A,
# 0.12 A at most, against the feedforward's 1.32 A): it reacts to an error of a few um
# that the adapting feedforward already keeps small. The feedforward run equals Table
# 5.1's adaptive run at thesis K = 1e3 (same seed, plant and identification). With a
# shorter identification (15 s, then 5 s of control) the PI helps by 2 %: the effect is
# within the run-to-run spread, not the clear degradation the thesis's figure shows.
# Report figure: fig5_4.png; the report marks the conclusion from the numbers.
schema_version: 1
name: fig5_4_adaptive_pi
kind: identification
description: Thesis Fig. 5.4, the PI's effect on the adaptive feedforward (K = 1e3).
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
  adaptive: true                # keep adapting while the controller runs
excitation:
  - {type: smoothed_random, label: smoothed_random, low: 0.0, high: 5.0, hold: 0.25,
     cutoff_hz: 4.0, units: A}
control:
  controller:
    mode: feedforward
    pi: {kp: 11279.0, ki: 306138.0}   # eq. 3.3's R(s), as the thesis prints it
    feedforward: {K: 9.090909e6}      # the thesis's K = 1e3 / 1.1e-4 (see table5_1_adaptive.yaml)
  reference: {include: references/sine_0_22mm.yaml}   # metres, 0.5 Hz
  window: [46.0, 48.0]
validation: {duration: 20.0, seed: 12345}
grid:
  control.controller.mode: [feedforward, both]
