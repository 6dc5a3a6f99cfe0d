# The initialisation pulse train of thesis Fig. 3.2: 5 A pulses, 1 s period, half duty.
type: pulse_train
label: pulse_train
high: 5.0
low: 0.0
period: 1.0
duty: 0.5
units: A
