# Thesis "step 0.1 mm" (Fig. 5.9b, Table 5.4): 0 until 1 s, then 0.1 mm.
type: step
units: m
label: step0.1mm
level: 1.0e-4
time: 1.0
