# 1 Hz sine around 2.5 A whose amplitude grows linearly from 0 to 2.5 A over the run.
type: increasing_sine
label: increasing_sine
amplitude_start: 0.0
amplitude_end: 2.5
offset: 2.5
frequency: 1.0
units: A
clip: [0.0, 5.0]
