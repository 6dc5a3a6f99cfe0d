# 1 Hz sine with a non-zero mean (2.5 A) and an amplitude redrawn every period, uniform in
# [0.2, 2.5] A (thesis Fig. 2.9d and Fig. 4.5b); seeded by the spec's seed.
type: random_sine
label: random_sine
amplitude_min: 0.2
amplitude_max: 2.5
offset: 2.5
frequency: 1.0
units: A
clip: [0.0, 5.0]
