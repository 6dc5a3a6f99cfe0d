# The simulated actuator of thesis section 5.2: the staircase hysteresis in series with the
# unit-DC-gain version of G(s) = 45.57 / (s^2 + 737.9 s + 5.439e5) exp(-0.002 s) (eq. 2.5);
# coil current limited to 0..5 A by the current-control interface.
hysteresis:
  include: hysteresis/actuator_piecewise.yaml
dynamics:
  num: [45.57]
  den: [1.0, 737.9, 5.439e5]
  delay: 0.002
  normalise: true
current_limits: [0.0, 5.0]
