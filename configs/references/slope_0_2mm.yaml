# Thesis "slope 0.2 mm" (Fig. 5.8, Table 5.4): a ramp from 0 to 0.2 mm over the 50 s run.
type: ramp
units: m
label: slope0.2mm
start: 0.0
end: 2.0e-4
t0: 0.0
t1: 50.0
