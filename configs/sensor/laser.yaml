# optoNCDT ILD 1420-200 (thesis Table 3.2): 8 um repeatability at 2 kHz, read through the
# second-order low-pass filter F(s) = 1/(1 + s/w_g)^2 at 10 Hz (eq. 3.1).
noise_std: laser
quantisation: 0.0
filter_hz: 10.0
