# The identification input of thesis section 4.3: a 0.1 Hz triangle over 0..5 A from 0 A.
type: triangle
label: triangle
amplitude: 2.5
offset: 2.5
frequency: 0.1
phase: -1.5707963267948966
units: A
clip: [0.0, 5.0]
