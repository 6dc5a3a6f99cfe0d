"""Closed-loop throughput: a 50 s, 2 kHz run in mode ``both`` with a 630-relay Preisach
feedforward model on the simulated actuator (staircase + normalised G + 2 ms delay, laser
noise, 10 Hz filter). Prints the median wall time of several runs after a warm-up, the
real-time factor, and whether a fresh process compiles anything (numba's cache).

Run: ``.venv/bin/python benchmarks/bench_loop.py``. Not a test: figures depend on the machine.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

import numpy as np

FS = 2000.0
DURATION = 50.0
REPEATS = 7


def blocks(model_n: int = 35):
    from msmctl.blocks.feedforward import Feedforward
    from msmctl.blocks.hysteresis import PiecewiseActuator, Preisach
    from msmctl.blocks.loop import Controller, Plant
    from msmctl.blocks.lti import actuator_tf
    from msmctl.blocks.pi import DiscretePI
    from msmctl.blocks.sensor import Sensor

    plant = Plant(PiecewiseActuator(), actuator_tf(normalised=True), 0.002, FS)
    model = Preisach.grid(n=model_n, density="random", seed=0, scale=1.1e-4, offset=1.1e-4)
    ff = Feedforward(model, 1e6, FS)
    sensor = Sensor(fs=FS, noise_std=8e-6, filter_hz=10.0)
    ctrl = Controller("both", sensor, DiscretePI(11279.0, 306138.0, FS), ff, FS)
    return plant, ctrl, sensor


def measure(model_n: int = 35) -> float:
    from msmctl.blocks.loop import run_closed_loop

    n = int(DURATION * FS)
    t = np.arange(n) / FS
    r = 1.1e-4 + 1.1e-4 * np.sin(2 * np.pi * 0.5 * t - np.pi / 2)
    times = []
    for i in range(REPEATS + 1):
        plant, ctrl, sensor = blocks(model_n)
        noise = sensor.noise(n, seed=1)
        t0 = time.perf_counter()
        _, done = run_closed_loop(plant, ctrl, r, noise)
        dt = time.perf_counter() - t0
        assert done == n
        if i:  # the first run compiles or loads the kernel
            times.append(dt)
    return statistics.median(times)


CACHE_PROBE = """
from msmctl._numba import enable_cache
enable_cache()
from benchmarks.bench_loop import blocks
import numpy as np
from msmctl.blocks.loop import run_closed_loop, simulate
plant, ctrl, _ = blocks()
run_closed_loop(plant, ctrl, np.zeros(10), np.zeros(10))
print(sum(simulate.stats.cache_misses.values()), sum(simulate.stats.cache_hits.values()))
"""


def main() -> None:
    for model_n in (35, 200):
        med = measure(model_n)
        relays = model_n * (model_n + 1) // 2
        print(f"closed loop, mode both, {relays}-relay Preisach feedforward, {DURATION:g} s at "
              f"{FS:g} Hz: median {med * 1e3:.1f} ms over {REPEATS} runs -> "
              f"{DURATION / med:,.0f}x real time")
    for attempt in ("first", "second"):
        out = subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True,
                             text=True, check=True).stdout.split()
        print(f"{attempt} fresh process: simulate compiled {out[0]} times, "
              f"loaded from cache {out[1]} times")


if __name__ == "__main__":
    main()
