"""The adaptive host's identifier process (msmctl.kinds.adaptive_process): the same
estimator state as feeding the pairs here, and its failures reported as what they are,
with the child gone and the shared block freed (no half-closed object left to trip over)."""

from __future__ import annotations

import copy
import os
import signal
from multiprocessing import shared_memory

import numpy as np
import pytest

from msmctl.build import make_path, mesh_thresholds
from msmctl.identification import RecursiveNNLSIdentifier
from msmctl.kinds.adaptive import HandOvers
from msmctl.kinds.adaptive_process import IdentifierProcess

EVERY = 200


def _estimator():
    fs = 2000.0
    rng = np.random.default_rng(3)
    a, b = mesh_thresholds({"n": 6})
    u = np.clip(np.cumsum(rng.normal(0, 0.05, 2000)) + 2.5, 0, 5)
    est = RecursiveNNLSIdentifier(a, b, make_path(fs, True, 10.0), step=5)
    est.fit(u, rng.normal(0, 1e-5, u.size) + 1e-4)
    est.start_adapting(gate=False)
    return est


def _pairs(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    return (np.clip(np.cumsum(rng.normal(0, 0.05, n)) + 2.5, 0, 5),
            rng.normal(0, 1e-5, n) + 1e-4)


def _gone(name: str) -> bool:
    try:
        shared_memory.SharedMemory(name=name).close()
    except FileNotFoundError:
        return True
    return False


def test_the_process_decides_as_the_estimator_here():
    est = _estimator()
    here = copy.deepcopy(est)
    u, y = _pairs(3 * EVERY)
    ip = IdentifierProcess(HandOvers(est), 2 * EVERY, EVERY)
    points_here = HandOvers(here)
    decisions = []
    for k in range(u.size):
        ip.put(u[k], y[k])
        if (k + 1) % EVERY == 0:
            here.update_many(u[k + 1 - EVERY : k + 1], y[k + 1 - EVERY : k + 1],
                             np.zeros(EVERY))
            ip.start_point(1.0, True)
            decisions.append((ip.finish_point(), points_here.point(1.0, True)))
            np.testing.assert_array_equal(ip.published()[0], here.published()[0])
    ip.close()
    assert [d for d, _ in decisions] == [h for _, h in decisions] == [1, 1, 1]
    np.testing.assert_array_equal(est.published()[0], here.published()[0])
    assert est.offers_ == here.offers_ == 3


def test_a_child_that_dies_is_reported_and_close_is_then_quiet():
    ip = IdentifierProcess(HandOvers(_estimator()), 2 * EVERY, EVERY)
    name = ip._shm.name
    u, y = _pairs(EVERY)
    for k in range(EVERY // 2):
        ip.put(u[k], y[k])
    ip._proc.kill()
    ip._proc.wait(10.0)
    ip.start_point(1.0, True)
    with pytest.raises(RuntimeError, match="the identifier process failed"):
        ip.finish_point()
    ip.close()  # the run's finally: nothing left to close, no AttributeError
    assert _gone(name)


def test_a_child_that_falls_behind_at_a_point_ends_the_run():
    ip = IdentifierProcess(HandOvers(_estimator()), 2 * EVERY, EVERY)
    name = ip._shm.name
    os.kill(ip._proc.pid, signal.SIGSTOP)  # as if the machine gave it no time at all
    try:
        u, y = _pairs(EVERY)
        for k in range(EVERY):
            ip.put(u[k], y[k])
        ip.start_point(1.0, True)
        with pytest.raises(RuntimeError, match="fell 0.5 s behind at a hand-over point"):
            ip.finish_point()
    finally:
        if ip._proc.poll() is None:
            os.kill(ip._proc.pid, signal.SIGKILL)
    assert ip._proc.poll() is not None
    ip.close()
    assert _gone(name)


def test_a_child_a_whole_ring_behind_ends_the_run():
    ip = IdentifierProcess(HandOvers(_estimator()), 2 * EVERY, EVERY)
    name = ip._shm.name
    os.kill(ip._proc.pid, signal.SIGSTOP)
    try:
        u, y = _pairs(2 * EVERY)
        for k in range(2 * EVERY):  # the ring holds these; the next would overwrite one
            ip.put(u[k], y[k])
        with pytest.raises(RuntimeError, match=f"fell {2 * EVERY} pairs"):
            ip.put(0.0, 0.0)
    finally:
        if ip._proc.poll() is None:
            os.kill(ip._proc.pid, signal.SIGKILL)
    ip.close()
    assert _gone(name)


_HOST = """
import sys, time
sys.path.insert(0, {tests!r})
from test_adaptive_process import EVERY, _estimator
from msmctl.kinds.adaptive import HandOvers
from msmctl.kinds.adaptive_process import IdentifierProcess
ip = IdentifierProcess(HandOvers(_estimator()), 2 * EVERY, EVERY, delay={delay})
print(ip._proc.pid, ip._shm.name, flush=True)
time.sleep(60)
"""


def _running(pid: int) -> bool:
    """Whether ``pid`` runs: an exited child not yet reaped by its new parent (a zombie)
    counts as gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.parametrize("delay", [0, 40])  # spinning before the points / relaxed
def test_a_host_killed_with_sigkill_leaves_no_child_and_no_shared_block(delay):
    # kill -9 of the host mid-run: nobody stops the child or frees the block, so the child
    # must notice its host is gone, free the block and end
    import subprocess
    import sys
    import time
    from pathlib import Path

    script = _HOST.format(tests=str(Path(__file__).parent), delay=delay)
    host = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            text=True)
    try:
        child_pid, name = host.stdout.readline().split()
        child_pid = int(child_pid)
        assert not _gone(name)
        host.kill()
        host.wait(10.0)
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and _running(child_pid):
            time.sleep(0.05)
        if _running(child_pid):
            os.kill(child_pid, signal.SIGKILL)
            pytest.fail("the identifier process outlived its killed host by 10 s")
        assert _gone(name)
    finally:
        if host.poll() is None:
            host.kill()


def test_ctrl_c_is_the_hosts_to_handle_and_does_not_kill_the_child():
    # Ctrl-C in a terminal signals the whole process group; the host stops the run (coil to
    # 0 A, status interrupted) and then closes the child, which must still be there
    est = _estimator()
    ip = IdentifierProcess(HandOvers(est), 2 * EVERY, EVERY)
    try:
        os.kill(ip._proc.pid, signal.SIGINT)
        u, y = _pairs(EVERY)
        for k in range(EVERY):
            ip.put(u[k], y[k])
        ip.start_point(1.0, True)
        assert ip.finish_point() == 1
        assert ip._proc.poll() is None
    finally:
        ip.close()
    assert est.offers_ == 1

