# Thesis "step 0.2 mm" (Fig. 5.9a, Table 5.4): 0 until 1 s, then 0.2 mm.
type: step
units: m
label: step0.2mm
level: 2.0e-4
time: 1.0
