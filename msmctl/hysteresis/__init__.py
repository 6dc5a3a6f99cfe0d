"""Hysteresis models: Preisach (relay loop and fast evaluator), the actuator's piecewise
staircase and Krasnosel'skii-Pokrovskii operators, all over the kernels in ``_kernels``."""

from msmctl.hysteresis.base import HysteresisModel
from msmctl.hysteresis.kp import KP
from msmctl.hysteresis.piecewise import PiecewiseActuator
from msmctl.hysteresis.preisach import Preisach

__all__ = ["KP", "HysteresisModel", "PiecewiseActuator", "Preisach"]
