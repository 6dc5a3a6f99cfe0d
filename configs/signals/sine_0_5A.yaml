# 1 Hz sine over the whole 0..5 A range, starting at 0 A (the thesis's "amplitude 5, 1 Hz").
type: sine
label: sine
amplitude: 2.5
offset: 2.5
frequency: 1.0
phase: -1.5707963267948966
units: A
clip: [0.0, 5.0]
