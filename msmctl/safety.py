"""Safety limits that no spec can switch off.

The coil of the MSM actuator is rated for 0..5 A (thesis, section 3.1). A spec whose
limits leave the rated range is refused; msmtarget clamps every current to the tighter of
the run's limits and its own rated range (from its config file, which no host can change),
and ramps the coil to 0 A when the host's heartbeat stops.
"""

from __future__ import annotations

import math

from msmctl.errors import SpecError
from msmctl.thesis import RATED_CURRENT_A

#: rated coil current range of the actuator (A)
RATED_CURRENT: tuple[float, float] = RATED_CURRENT_A


def check_current_limits(
    lo: float, hi: float, *, file: str | None = None, key: str = "controller.limits"
) -> tuple[float, float]:
    """Check a spec's current limits against the rated range.

    Parameters
    ----------
    lo, hi : float
        Lower and upper current limits (A) asked for by the spec.
    file, key : str, optional
        Where the limits came from, for the error message.

    Returns
    -------
    tuple of float
        ``(lo, hi)`` as floats.

    Raises
    ------
    SpecError
        If a limit is not finite, ``lo > hi``, or the range leaves :data:`RATED_CURRENT`.
    """
    try:
        lo_f, hi_f = float(lo), float(hi)
    except (TypeError, ValueError):
        raise SpecError(
            f"current limits must be numbers, got {lo!r}, {hi!r}", file=file, key=key
        ) from None
    if not (math.isfinite(lo_f) and math.isfinite(hi_f)):
        raise SpecError(
            f"current limits must be finite, got [{lo_f}, {hi_f}] A", file=file, key=key
        )
    if lo_f > hi_f:
        raise SpecError(
            f"lower current limit {lo_f} A is above the upper {hi_f} A", file=file, key=key
        )
    r_lo, r_hi = RATED_CURRENT
    if lo_f < r_lo or hi_f > r_hi:
        raise SpecError(
            f"current limits [{lo_f}, {hi_f}] A exceed the actuator's rated range "
            f"[{r_lo}, {r_hi}] A",
            file=file,
            key=key,
        )
    return lo_f, hi_f


def clamp_current(u: float, lo: float = RATED_CURRENT[0], hi: float = RATED_CURRENT[1]) -> float:
    """Clamp a current command (A) to ``[lo, hi]``; NaN becomes ``lo`` (closest to off)."""
    if u != u:  # NaN: never pass it on to the coil
        return lo
    return lo if u < lo else hi if u > hi else u
