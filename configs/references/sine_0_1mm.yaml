# Thesis "sinusoidal reference 0.1 mm" (Table 5.3, Fig. 5.7b): a sine between 0 and 0.1 mm,
# 0.5 Hz (one period in the MSE window [46, 48] s), starting at the bottom.
type: sine
units: m
label: sine0.1mm
amplitude: 5.0e-5
offset: 5.0e-5
frequency: 0.5
phase: -1.5707963267948966
