"""The thesis's constants, defined once; everything else refers to them.

SI units throughout: A, m, s, Hz, rad/s, kg.
"""

from __future__ import annotations

#: sampling rate of the thesis's real-time loop, Hz
FS_HZ = 2000.0
#: numerator and denominator of G(s) without the delay, current (A) to displacement (m),
#: eq. 2.5: G(s) = 45.57 / (s^2 + 737.9 s + 5.439e5) exp(-0.002 s)
ACTUATOR_NUM = (45.57,)
ACTUATOR_DEN = (1.0, 737.9, 5.439e5)
#: input (dead-time) delay of the actuator, s (eq. 2.5)
ACTUATOR_DELAY_S = 0.002
#: moving mass of the actuator, kg (section 2.1)
ACTUATOR_MASS_KG = 0.0015
#: laser sensor repeatability at 2 kHz, m (Table 3.2): the ``noise_std: laser`` preset
LASER_NOISE_STD_M = 8e-6
#: cut-off of the sensor's second-order low-pass filter F, Hz (eq. 3.1)
SENSOR_FILTER_HZ = 10.0
#: rated coil current range of the actuator, A (section 3.1)
RATED_CURRENT_A = (0.0, 5.0)
#: the PI's Bode-synthesis design point (section 3.2, eq. 3.2): crossover and phase margin
PI_BANDWIDTH_RAD_S = 31.4
PI_PHASE_MARGIN_DEG = 80.0
