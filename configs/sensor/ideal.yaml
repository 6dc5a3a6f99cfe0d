# A noise-free sensor, still read through the 10 Hz filter of eq. 3.1.
noise_std: 0.0
quantisation: 0.0
filter_hz: 10.0
