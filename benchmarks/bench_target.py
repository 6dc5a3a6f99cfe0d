"""msmtarget's timing at 2 kHz, idle and under load, beside a Python paced loop.

Four runs of ``--seconds`` (default 60) each, one after the other in one process:

* msmtarget (``make target``'s build, SCHED_FIFO where permitted) running an open-loop set
  on its ``sim`` I/O (the thesis actuator), idle and with two CPU burners; the figures are
  its log's per-tick wake-up latency and execution time (every tick, not a sample of them)
  and its overrun count;
* the Python paced loop msmctl's removed target emulator ran (up to commit 169833f): sleep
  most of the period, spin the last 100 us on the clock, SCHED_FIFO, and per tick one
  plant step through the numba step functions and one UDP datagram to a local sink. It is
  rebuilt here as a reference, its wake-up latency and work timed the same way.

With ``cyclictest`` (Debian rt-tests) on PATH, the floor of this machine too: a bare
``clock_nanosleep(TIMER_ABSTIME)`` loop at the same priority, idle and loaded.

A burner is ``python -c 'while True: pass'``; both are killed at the end of their run.
On a shared VM, quote the medians and ratios of one run, side by side, and the maxima as
measured (hypervisor stalls), never as a bound.

Run: ``.venv/bin/python benchmarks/bench_target.py [--seconds 60] [--write-results]``.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
from _results import add_results_option, recorded

FS = 2000.0
SPEC = "experiments/thesis/hardware/table5_4_energy.yaml"


@contextmanager
def burners(n: int):
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(0.5 if n else 0.0)
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _row(name: str, wake_ns: np.ndarray, exec_ns: np.ndarray, overruns: int) -> str:
    w, e = wake_ns / 1e3, exec_ns / 1e3
    return (
        f"  {name:<34} wake p50 {np.percentile(w, 50):7.1f}  p99 {np.percentile(w, 99):7.1f}"
        f"  max {w.max():9.1f} us | exec p50 {np.percentile(e, 50):6.1f}  p99 "
        f"{np.percentile(e, 99):6.1f}  max {e.max():8.1f} us | overruns {overruns}"
    )


def run_msmtarget(seconds: float) -> tuple[np.ndarray, np.ndarray, int, str]:
    """One open-loop run of ``seconds`` on a local msmtarget; its log's timing."""
    from msmctl.backends.msmtarget import LocalTarget
    from msmctl.backends.paramset import open_loop
    from msmctl.backends.udp import Link
    from msmctl.build import plant_file_for_spec
    from msmctl.kinds.on_target import run_on_link

    n = int(seconds * FS)
    t = np.arange(n) / FS
    u = 2.5 + 2.0 * np.sin(2 * math.pi * 0.5 * t)
    with LocalTarget(plant_file_for_spec(SPEC, n)) as tp:
        link = Link(tp.address, str(tp.key_file), overrun_max_row_s=0.0)
        run, _ = run_on_link(link, open_loop(u, fs=FS, u_lo=0.0, u_hi=5.0, **link.policy(FS)))
        run.discard()
        err = tp.stderr()
        rt = (
            "SCHED_FIFO"
            if "loop thread: SCHED_FIFO" in err and "not permitted" not in err
            else "no real-time"
        )
    recs = run.records
    assert recs.size == n, (run.status, run.message)
    overruns = int(np.count_nonzero(recs["flags"] & 4))
    return recs["wake_ns"].astype(float), recs["exec_ns"].astype(float), overruns, rt


def run_python_loop(seconds: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The removed emulator's pacing and per-tick work, rebuilt (see the module docstring)."""
    from msmctl.backends.realtime import realtime_priority
    from msmctl.blocks.sensor import measure
    from msmctl.build import spec_plant

    sp = spec_plant(SPEC)
    plant = sp.plant
    plant.reset()
    plant.advance(0.0)  # compile, or load from numba's cache, before the loop
    measure(plant.output(), 0.0, 0.0)
    plant.reset()
    noise = np.random.default_rng(sp.seed).normal(0.0, sp.noise, int(seconds * FS) + 1)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(sink.getsockname())
    out.setblocking(False)
    n = int(seconds * FS)
    period = int(1e9 / FS)
    spin = 100_000
    wake = np.zeros(n)
    work = np.zeros(n)
    overruns = 0
    clock = time.monotonic_ns
    payload = bytearray(72)
    with realtime_priority():
        start = clock() + 10_000_000
        for k in range(n):
            due = start + k * period
            left = due - clock() - spin
            if left > 0:
                time.sleep(left / 1e9)
            while clock() < due:
                pass
            t0 = clock()
            plant.advance(2.5)
            y = measure(plant.output(), noise[k], 0.0)
            payload[0:8] = int(y * 1e12 % 2**63).to_bytes(8, "little")
            try:
                out.send(payload)
            except BlockingIOError:
                pass
            t1 = clock()
            wake[k], work[k] = t0 - due, t1 - t0
            if t1 > due + period:
                overruns += 1
            if k % 4096 == 0:  # drain the sink now and then
                try:
                    while True:
                        sink.recv(128, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    pass
    return wake, work, overruns


def cyclictest(seconds: float) -> str | None:
    """``cyclictest``'s wake-up latency p50/p99/max (us) at 2 kHz and priority 80, from its
    1-us histogram; None without it."""
    if shutil.which("cyclictest") is None:
        return None
    res = subprocess.run(
        [
            "cyclictest",
            "--mlockall",
            "--priority=80",
            "--interval=500",
            "--distance=0",
            "--threads=1",
            "-q",
            "--histogram=20000",
            f"--duration={int(seconds)}",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    counts = [
        tuple(map(int, ln.split()))
        for ln in res.stdout.splitlines()
        if re.fullmatch(r"\d+\s+\d+", ln.strip())
    ]
    m = re.search(r"# Max Latencies:\s*(\d+)", res.stdout)
    if not counts or not m:
        return res.stderr[-200:] or res.stdout[-200:]
    us = np.array([c[0] for c in counts], dtype=float)
    n = np.array([c[1] for c in counts], dtype=float)
    cum = np.cumsum(n) / n.sum()
    p50, p99 = (us[np.searchsorted(cum, q)] for q in (0.5, 0.99))
    return f"wake p50 {p50:7.1f}  p99 {p99:7.1f}  max {float(m.group(1)):9.1f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_target", "msmtarget at 2 kHz, idle and with two CPU burners", args.write_results
    ):
        run(args.seconds)


def run(s: float) -> None:
    """The four runs (and cyclictest's floor), one line each."""
    print(
        f"bench_target: {s:g} s per run at {FS:g} Hz, {os.cpu_count()} CPUs, "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    rows = []
    for load in (0, 2):
        label = "idle" if not load else f"{load} burners"
        with burners(load):
            w, e, o, rt = run_msmtarget(s)
        rows.append(_row(f"msmtarget ({rt}), {label}", w, e, o))
        print(rows[-1], flush=True)
        with burners(load):
            w, e, o = run_python_loop(s)
        rows.append(_row(f"Python paced loop, {label}", w, e, o))
        print(rows[-1], flush=True)
        with burners(load):
            floor = cyclictest(s)
        if floor:
            print(f"  {'cyclictest floor, ' + label:<34} {floor}", flush=True)


if __name__ == "__main__":
    main()
