"""The adaptive host's identifier in a process of its own.

:class:`~msmctl.kinds.adaptive.RLSAdaptiveHost` with ``process=True``: the host's
period stores each completed pair in a shared-memory ring and goes on; a child process
feeds the pairs to the identifier and, at each hand-over point, decides
(:class:`~msmctl.kinds.adaptive.HandOvers`) and publishes the weights to hand over. The
host never shares its GIL with the identifier: measured on the emulator, a worker thread's
GIL hand-offs cost the host 0.5-0.75 % of its deadlines, the same identifier load in
another process 0.085 %. The arithmetic is the worker thread's, so the simulation's, bit
for bit. The host takes each decision ``delay`` samples after its point
(``identifier.adapt_delay``), so with a delay it does not wait for the child at all.

Shared layout (one block): the ring ``u``, ``y``, ``e`` (``cap`` float64 each); the
published weights and offset (``n + 1`` float64); the point's squared error and whether
the reference moved (2 float64); counters (int64): pairs written (host), pairs taken
(child), the pending point's pair count, the point's number (host) and the number of
the last point decided (child), the decision, stop, failed.
"""

from __future__ import annotations

import copy
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
import traceback
from multiprocessing import shared_memory

import numpy as np

#: the child's command line program
_CHILD = "from msmctl.kinds.adaptive_process import _child_main; _child_main()"
# counters
WRITTEN, TAKEN, POINT_AT, POINT_SEQ, DECIDED_SEQ, DECISION, STOP, FAILED = range(8)
N_COUNTERS = 8
#: the child's pause when it has caught up (s)
POLL_S = 0.0005
#: the host's pause while it waits for the child's decision (s)
WAIT_S = 0.00002
#: pairs before a hand-over point from which the child polls without pausing (when the
#: host waits at the point: no delay)
SPIN_PAIRS = 8
#: the child's pause when it has caught up and the host does not wait at the points (a
#: delay of at least :data:`RELAXED_MIN_DELAY` samples): fewer wake-ups beside the loop
RELAXED_POLL_S = 0.002
#: the smallest delay (samples at 2 kHz: 10 ms) with which the child polls relaxed
RELAXED_MIN_DELAY = 20


def _views(buf, cap: int, n_relays: int):
    """numpy views of the shared block: ``(u, y, e, weights, point, counters)``."""
    f = np.ndarray((3 * cap + n_relays + 1 + 2,), dtype=np.float64, buffer=buf)
    c = np.ndarray((N_COUNTERS,), dtype=np.int64, buffer=buf,
                   offset=f.nbytes)
    u, y, e = f[:cap], f[cap:2 * cap], f[2 * cap:3 * cap]
    w = f[3 * cap:3 * cap + n_relays + 1]
    p = f[3 * cap + n_relays + 1:]
    return u, y, e, w, p, c


def _size(cap: int, n_relays: int) -> int:
    return 8 * (3 * cap + n_relays + 1 + 2) + 8 * N_COUNTERS


def feed_ring(estimator, u: np.ndarray, y: np.ndarray, e: np.ndarray, taken: int,
              upto: int) -> int:
    """Feed the ring's pairs ``[taken, upto)`` (counted from the start of the run) to
    ``estimator.update_many``, in at most two segments; returns ``upto``."""
    cap = u.size
    while taken < upto:
        a = taken % cap
        b = min(cap, a + (upto - taken))
        estimator.update_many(u[a:b], y[a:b], e[a:b])
        taken += b - a
    return taken


def _send(stream, data: bytes) -> None:
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _recv(stream) -> bytes:
    head = stream.read(8)
    if len(head) < 8:
        raise EOFError("the other side closed the pipe")
    (size,) = struct.unpack("<Q", head)
    return stream.read(size)


def _child_main() -> None:
    """Entry point of the child (``python -c "...; _child_main()"``): its
    settings and the estimator come pickled on stdin, answers go framed to stdout."""
    # Ctrl-C in a terminal reaches the whole process group: the host handles it (coil to
    # 0 A, the run interrupted) and then stops this child, which must not die of it first
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    name, cap, n_relays, every, points, relaxed = pickle.loads(_recv(sys.stdin.buffer))
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write into the answer stream
    _child(name, cap, n_relays, every, points, out, relaxed)


def _child(name: str, cap: int, n_relays: int, every: int, points, out,
           relaxed: bool = False) -> None:
    """The child's loop: feed ``points.estimator``, decide at the points (``points``: a
    :class:`~msmctl.kinds.adaptive.HandOvers`), publish; the estimator back at stop.

    Within :data:`SPIN_PAIRS` pairs of the next point it does not sleep, so the host
    gets its decision within the period; ``relaxed`` (a delay long enough) it never spins
    and pauses :data:`RELAXED_POLL_S` when caught up."""
    poll_s = RELAXED_POLL_S if relaxed else POLL_S
    spin = 0 if relaxed else SPIN_PAIRS
    shm = shared_memory.SharedMemory(name=name)
    # the host owns the block and unlinks it; Python < 3.13 registers an attached block
    # with this process's resource tracker too, which would unlink it when the child ends
    from multiprocessing import resource_tracker

    resource_tracker.unregister(shm._name, "shared_memory")
    u, y, e, w, p, c = _views(shm.buf, cap, n_relays)
    try:
        # load (or compile) every kernel the loop calls before the host starts, on a copy:
        # a first call inside the run would put the child a second behind at the first point
        warm = copy.deepcopy(points)
        z = np.zeros(2)
        warm.estimator.update_many(z, z.copy(), z.copy())
        warm.point(0.0, True)
        warm.estimator.published()
        del warm
        est = points.estimator
        taken, next_point = 0, every
        host = os.getppid()
        _send(out, b"ready")
        while True:
            written = int(c[WRITTEN])
            pending = int(c[POINT_SEQ]) != int(c[DECIDED_SEQ])
            at = int(c[POINT_AT]) if pending else -1
            upto = min(written, at) if pending else written
            if taken < upto:
                taken = feed_ring(est, u, y, e, taken, upto)
                c[TAKEN] = taken
            elif pending and taken == at:
                decision = points.point(float(p[0]), bool(p[1]))
                wts, off = est.published()
                w[:-1], w[-1] = wts, off
                c[DECISION] = decision
                c[DECIDED_SEQ] = c[POINT_SEQ]
                next_point = (at // every + 1) * every
            elif c[STOP]:
                break
            elif os.getppid() != host:
                # the host is gone without a stop (kill -9): nobody is left to stop this
                # loop or to free the block, so free it and end
                resource_tracker.register(shm._name, "shared_memory")  # unlink unregisters
                shm.unlink()
                return
            elif written < next_point - spin:
                time.sleep(poll_s)
        _send(out, pickle.dumps(est))
    except BaseException:
        c[FAILED] = 1
        _send(out, pickle.dumps(traceback.format_exc()))
    finally:
        del u, y, e, w, p, c
        shm.close()


class IdentifierProcess:
    """The identifier of an adaptive host in a child process (see the module docstring).

    Parameters
    ----------
    points : msmctl.kinds.adaptive.HandOvers
        The hand-over rule and its estimator (a RecursiveNNLSIdentifier in adapting mode),
        pickled to the child; the estimator's final state is copied back into
        ``points.estimator`` by :meth:`close`.
    cap : int
        Ring length in pairs (at least the pairs between two hand-over points).
    every : int
        Samples between hand-over points (the child stays awake just before each).
    delay : int
        Samples from a point to its decision's use; from :data:`RELAXED_MIN_DELAY` on the
        child wakes less often and never spins (it has that long to decide).
    """

    #: seconds the child may take to start (imports, numba's cache) or to answer at stop
    START_TIMEOUT_S = 120.0
    #: seconds the host waits at a hand-over point before it gives the run up (the
    #: target's watchdog has long set 0 A by then)
    POINT_TIMEOUT_S = 0.5

    def __init__(self, points, cap: int, every: int, delay: int = 0) -> None:
        estimator = points.estimator
        self.estimator, self.cap, self.n = estimator, int(cap), int(estimator.n_relays)
        self._shm = shared_memory.SharedMemory(create=True, size=_size(self.cap, self.n))
        self.u, self.y, self.e, self.w, self.p, self.c = _views(self._shm.buf, self.cap,
                                                                 self.n)
        self.c[:] = 0
        # a fresh interpreter on this module (as the target emulator is started): nothing
        # of the caller's main script runs again in it, whatever that script is
        # (-c, not -m: msmctl.kinds imports this module, so -m would run a second copy of
        # it as __main__, and runpy warns about that on the child's stderr)
        self._proc = subprocess.Popen([sys.executable, "-c", _CHILD],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        relaxed = int(delay) >= RELAXED_MIN_DELAY
        _send(self._proc.stdin, pickle.dumps((self._shm.name, self.cap, self.n, int(every),
                                              points, relaxed)))
        if self._answer(self.START_TIMEOUT_S, "start") != b"ready":
            self.kill()
            raise RuntimeError("the identifier process did not start")
        self.written = 0
        self.seq = 0
        self.waited = False

    def _answer(self, timeout: float, what: str) -> bytes:
        """The child's next answer, or RuntimeError (killed) if it gives none in time."""
        ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
        try:
            if not ready:
                raise EOFError
            return _recv(self._proc.stdout)
        except EOFError:
            self.kill()
            raise RuntimeError(f"the identifier process did not {what}") from None

    @property
    def running(self) -> bool:
        """Whether the child is there to take pairs (neither closed nor killed)."""
        return self._shm is not None

    def put(self, u: float, y: float) -> None:
        """Store one pair (the child takes it when it can); RuntimeError (the child killed)
        when the ring is full: the child is a whole ring behind."""
        if self.written - int(self.c[TAKEN]) >= self.cap:
            self.kill()
            raise RuntimeError(f"the identifier process fell {self.cap} pairs (its whole "
                               f"ring) behind")
        j = self.written % self.cap
        self.u[j], self.y[j] = u, y
        self.written += 1
        self.c[WRITTEN] = self.written  # after the pair: the child reads the count first

    def start_point(self, sq_error: float, r_moved: bool) -> None:
        """A hand-over point after the pairs stored so far: the child decides once it has
        taken them (see ``HandOvers.point``); the host goes on storing pairs meanwhile."""
        self.p[0], self.p[1] = sq_error, float(r_moved)
        self.c[POINT_AT] = self.written
        self.seq += 1
        self.c[POINT_SEQ] = self.seq  # last: it makes the point visible

    def decided(self) -> bool:
        """Whether the child has decided at the last point (never waits)."""
        return int(self.c[DECIDED_SEQ]) == self.seq

    def finish_point(self) -> int:
        """The child's decision at the last point, 1, -1 or 0, waiting for it if it is not
        there yet (:attr:`waited`); its weights are then :meth:`published`."""
        waited = False
        t0 = time.monotonic()
        while int(self.c[DECIDED_SEQ]) != self.seq:
            waited = True
            if self.c[FAILED] or self._proc.poll() is not None:
                self._fail()
            if time.monotonic() - t0 > self.POINT_TIMEOUT_S:
                taken, at = int(self.c[TAKEN]), int(self.c[POINT_AT])
                self.kill()
                raise RuntimeError(f"the identifier process fell {self.POINT_TIMEOUT_S:g} s "
                                   f"behind at a hand-over point (it had taken {taken} of "
                                   f"the {at} pairs before it)")
            # a real sleep, not sleep(0): the host's loop runs under SCHED_FIFO, where a
            # yield keeps the CPU from the child (an ordinary process) it waits for
            time.sleep(WAIT_S)
        self.waited = waited
        return int(self.c[DECISION])

    def published(self) -> tuple[np.ndarray, float]:
        """The weights in use after the last decision and their offset (as the estimator's
        ``published``, so :func:`~msmctl.kinds.adaptive.hand_over` takes this object)."""
        return self.w[:-1], float(self.w[-1])

    def close(self) -> None:
        """Let the child take every pair, stop it and copy its estimator back (nothing,
        once :meth:`kill` ended it: the run has already failed with the reason)."""
        if self._shm is None:
            return
        while int(self.c[TAKEN]) < self.written:
            if self.c[FAILED] or self._proc.poll() is not None:
                self._fail()
            time.sleep(0.0005)
        self.c[STOP] = 1
        got = pickle.loads(self._answer(self.START_TIMEOUT_S, "stop"))
        self._proc.wait(10.0)
        self._release()
        if isinstance(got, str):
            raise RuntimeError(f"the identifier process failed:\n{got}")
        self.estimator.__dict__.update(got.__dict__)

    def _fail(self) -> None:
        try:
            msg = pickle.loads(self._answer(1.0, "answer"))
        except RuntimeError:
            msg = "it exited"
        self.kill()
        raise RuntimeError(f"the identifier process failed: {msg}")

    def kill(self) -> None:
        """End the child now (an error, an interrupted run) and free the shared block."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(5.0)
        self._release()

    def _release(self) -> None:
        if self._shm is None:
            return
        del self.u, self.y, self.e, self.w, self.p, self.c
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:  # already gone: nothing left to free
            pass
        self._shm = None
