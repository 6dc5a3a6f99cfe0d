# Thesis "sinusoidal reference 0.22 mm" (Table 5.3, Fig. 5.7a): msmctl reads it as a sine
# between 0 and 0.22 mm (the full stroke). The thesis gives no frequency: msmctl uses 0.5 Hz,
# so the MSE window [46, 48] s holds exactly one period; it starts at the bottom (phase -pi/2).
type: sine
units: m
label: sine0.22mm
amplitude: 1.1e-4
offset: 1.1e-4
frequency: 0.5
phase: -1.5707963267948966
