# Three KP operators for the actuator's staircase (thesis section 4.3: 12 parameters),
# the values of msmctl.blocks.hysteresis.KP.actuator_staircase(); alpha/beta/widths in A, weights
# and offset in m.
type: kp
alpha: [2.1575, 3.5025, 4.76]
beta: [0.4975, 1.7425, 3.12]
weights: [3.45e-5, 3.7e-5, 3.85e-5]
widths: [0.055, 0.055, 0.07]
offset: 1.1e-4
