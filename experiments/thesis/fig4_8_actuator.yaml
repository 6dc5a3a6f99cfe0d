# Thesis Fig. 4.8/4.9 (section 4.3) in simulation: the actuator's staircase hysteresis
# (PiecewiseActuator, Appendix B.2) + normalised G + 2 ms delay + 8 um laser noise + 10 Hz
# filter F. Excitations: the thesis's 0.1 Hz 0..5 A triangle (20 s), and a richer one
# (the triangle, then 120 s of smoothed random levels) that reverses all over the plane.
# Methods compared: online recursive through the known path (filtered regressors),
# the thesis's recursive on filtered data (unfiltered model), offline NNLS through the path
# (Hammerstein) and a 3-operator KP fit through the path. The mesh sweep shows what the
# narrow switching ramps (0.05..0.09 A) need.
schema_version: 1
name: fig4_8_actuator
kind: identification
description: Thesis Fig. 4.8, identification of the actuator staircase through the sensor.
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
identifier: &identifier
  method: nnls
  mesh: {n: 35, lo: 0.001, hi: 4.99}
  through_path: true            # regressors filtered like the measurement
  step: 20                      # NNLS: every 20th sample is a regression row
excitation:
  - {type: triangle, label: triangle, amplitude: 2.5, offset: 2.5, frequency: 0.1,
     phase: -1.5707963267948966, units: A, clip: [0.0, 5.0]}
  - {type: smoothed_random, label: smoothed_random, low: 0.0, high: 5.0, hold: 1.0,
     cutoff_hz: 1.0, units: A}
validation: {duration: 20.0, seed: 12345}
# Methods compared (the grid below): the online recursive identifier through the path, the
# thesis's recursive identifier on filtered data, offline NNLS through the path on the
# n = 35 mesh, the same refined 8x around the relays the first pass weighted (the narrow
# ramps need thresholds within a fraction of their 0.05-0.09 A width; a uniform mesh that
# fine would be n ~ 280), and the 3-operator KP fit through the path.
# Each method's validation error (val_rmse_m) and relay count (n_relays) are in the
# report's table of this experiment, tables/runs_fig4_8_actuator.csv (msmctl report).
# Each method takes only its own settings: the recursive ones an NLMS step (gain) and,
# through the path, its regularisation relative to (2 max|g|)^2 (eps); KP the rows' step.
grid:
  identifier:
    - {method: recursive, mesh: {n: 35, lo: 0.001, hi: 4.99}, gain: 0.05, eps: 10.0}
    - {method: recursive_unfiltered, mesh: {n: 35, lo: 0.001, hi: 4.99}, gain: 0.05}
    - *identifier
    - {<<: *identifier, refine: 8, label: nnls_refined}
    - {method: kp, through_path: true, step: 20}
