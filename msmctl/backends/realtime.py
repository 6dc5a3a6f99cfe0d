"""Real-time scheduling for the paced loops (target ticks, host answers), where allowed."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

#: SCHED_FIFO priority of the paced loops: above every ordinary process, below the kernel's
#: own real-time threads (1..99; Linux keeps 5 % of each second for other tasks anyway)
PRIORITY = 10


@contextmanager
def realtime_priority(priority: int = PRIORITY) -> Iterator[bool]:
    """Run the calling thread under SCHED_FIFO while inside; yields whether it could.

    A real-time target runs its loop at real-time priority; on a shared machine the host's
    loop needs it too, or the scheduler's time slices (milliseconds) stall it past the
    target's watchdog. Where the OS refuses (no privilege, another OS), nothing changes.
    """
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, old_policy, old_param)
