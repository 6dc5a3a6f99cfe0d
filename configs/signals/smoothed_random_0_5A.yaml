# A smoothed random current in 0..5 A (new level every 0.5 s, 2 Hz second-order smoothing),
# for identification (thesis section 5.1's "random input signal").
type: smoothed_random
label: smoothed_random
low: 0.0
high: 5.0
hold: 0.5
cutoff_hz: 2.0
units: A
