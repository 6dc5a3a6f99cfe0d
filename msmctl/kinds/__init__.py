"""Experiment kinds: one module per kind, each a function ``(spec, *, progress, ...) ->
RunResult`` registered here under its spec's ``kind``.

Adding a kind: write its spec class in :mod:`msmctl.spec.schema`, its module here, and
add it to :data:`EXPERIMENTS` (and to :data:`HARDWARE_KINDS` if it runs over UDP).
"""

from __future__ import annotations

from collections.abc import Callable

from msmctl.kinds import hysteresis, identification, tracking
from msmctl.kinds.hysteresis import run_hysteresis
from msmctl.kinds.identification import run_identification_spec
from msmctl.kinds.tracking import run_tracking
from msmctl.store import RunResult

#: experiment ``kind`` -> function(spec, *, progress, ...) -> RunResult
EXPERIMENTS: dict[str, Callable[..., RunResult]] = {
    "hysteresis": run_hysteresis,
    "tracking": run_tracking,
    "identification": run_identification_spec,
}
#: experiment ``kind`` -> check(spec, shown) -> warnings: what can be known before the run
#: (raises SpecError for what must not run)
CHECKS: dict[str, Callable[..., list[str]]] = {
    "tracking": tracking.check,
    "identification": identification.check,
    "hysteresis": hysteresis.check,
}
#: kinds that can run on the hardware (udp) backend
HARDWARE_KINDS = ("hysteresis", "tracking", "identification")
BACKENDS = ("sim", "udp")

__all__ = ["BACKENDS", "CHECKS", "EXPERIMENTS", "HARDWARE_KINDS"]
