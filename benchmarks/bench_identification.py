"""Throughput of the online identifiers at 630 relays (2 kHz): prints the real-time factor.

Run: ``.venv/bin/python benchmarks/bench_identification.py``. Not a test: the figures
depend on the machine. Compilation is excluded (a warm-up run first).
"""

from __future__ import annotations

import time

import numpy as np

from msmctl.blocks.hysteresis import Preisach
from msmctl.identification import FilteredPreisachIdentifier, RecursivePreisachIdentifier
from msmctl.kinds.identification import fig4_2_inputs, make_path, measure

FS = 2000.0


def _rate(make, u, y, repeat=3):
    make().fit(u[:2000], y[:2000])  # compile / warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        make().fit(u, y)
        best = min(best, time.perf_counter() - t0)
    return (u.size / FS) / best


def main() -> None:
    true = Preisach.grid(35, 0.001, 4.99, density="random", seed=1)
    u = fig4_2_inputs(FS, 30.0)["sine_then_random"]
    true.reset()
    y = true.apply(u)
    rt = _rate(lambda: RecursivePreisachIdentifier(true.alpha, true.beta), u, y)
    print(f"recursive identifier, L=630, {u.size / FS:.0f} s at 2 kHz: {rt:,.0f}x real time")
    path = make_path(FS, dynamics=True, filter_hz=10.0)
    yf = measure(true, u, FS, dynamics=True, filter_hz=10.0)["y"]
    rtf = _rate(lambda: FilteredPreisachIdentifier(true.alpha, true.beta, path), u, yf, 1)
    print(f"filtered identifier (G_n + delay + F regressors), L=630: {rtf:,.0f}x real time")


if __name__ == "__main__":
    main()
