# The linear actuator model G(s) of eq. 2.5 alone (m/A), with its 2 ms delay.
hysteresis: null
dynamics:
  num: [45.57]
  den: [1.0, 737.9, 5.439e5]
  delay: 0.002
  normalise: false
current_limits: [0.0, 5.0]
