"""Hysteresis models: Preisach (relay loop and fast evaluator), the actuator's piecewise
staircase and Krasnosel'skii-Pokrovskii operators, all over the kernels in ``_kernels``."""

from msmctl.blocks.hysteresis.base import HysteresisModel
from msmctl.blocks.hysteresis.kp import KP
from msmctl.blocks.hysteresis.piecewise import PiecewiseActuator
from msmctl.blocks.hysteresis.preisach import Preisach, RelayParams

__all__ = ["KP", "HysteresisModel", "PiecewiseActuator", "Preisach", "RelayParams"]
