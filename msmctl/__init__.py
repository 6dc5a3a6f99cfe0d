"""msmctl: experiment runner for hysteresis modelling, identification and position
control of Magnetic Shape Memory (MSM) actuators.

Light on purpose: importing :mod:`msmctl` pulls in no numba, h5py or matplotlib, so the
CLI starts instantly. Import the sub-modules you need.
"""

__version__ = "0.1.0"
