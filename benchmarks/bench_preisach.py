"""Throughput of the Preisach evaluators (samples/s) and their real-time factor at 2 kHz.

Run: ``.venv/bin/python benchmarks/bench_preisach.py [--repeats 5] [--write-results]``.
Prints the fast evaluator at n = 35 and n = 1000, the numba relay loop at n = 35 and a
plain per-sample vectorised numpy evaluation at n = 35 (``np.where`` over all relays per
sample), each the median of several repeats after a warm-up, plus the ratio fast / numpy
at n = 35. Then the memory of building an n = 3000 mesh (4.5 M relays, fresh processes,
``tracemalloc``): its peak against what the model keeps, beside the straightforward numpy
construction of the same tables (``np.unique`` ranks, ``np.add.at``, two ``cumsum``,
``np.concatenate``).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
from _results import add_results_option, recorded

from msmctl.blocks.hysteresis import Preisach

FS = 2000.0


def test_input(n_samples: int) -> np.ndarray:
    """A 2 kHz test current: a slow full-range sine with a fast small dither (many reversals)."""
    t = np.arange(n_samples) / FS
    return 2.5 + 2.4 * np.sin(2 * np.pi * 1.0 * t) + 0.05 * np.sin(2 * np.pi * 370.0 * t)


def numpy_per_sample(model: Preisach, u: np.ndarray) -> np.ndarray:
    """The obvious vectorised evaluation: every relay, every sample, in numpy."""
    alpha, beta, w = model.alpha, model.beta, model.weights
    gamma = -np.ones(alpha.size)
    out = np.empty(u.size)
    for k, x in enumerate(u):
        gamma = np.where(x <= beta, -1.0, np.where(x >= alpha, 1.0, gamma))
        out[k] = w @ gamma
    return out


def median_rate(run, n_samples: int, repeats: int) -> float:
    """Median samples/s of ``run()`` over ``repeats`` timed calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return n_samples / statistics.median(times)


def main() -> None:
    """Parse the arguments, run both parts, write the results if asked."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_preisach",
        "Preisach evaluators' throughput and a mesh build's memory",
        args.write_results,
    ):
        throughput(args.repeats)
        mesh_memory()


def throughput(repeats: int) -> None:
    """Time the evaluators and print one line per case."""

    m35 = Preisach.grid(n=35, density="random", seed=0, evaluator="fast")
    r35 = Preisach.grid(n=35, density="random", seed=0, evaluator="relay")
    t0 = time.perf_counter()
    m1000 = Preisach.grid(n=1000, density="random", seed=0, evaluator="fast")
    build = time.perf_counter() - t0

    cases = [
        ("fast   n=35   (630 relays)", m35, 2_000_000),
        ("fast   n=1000 (500500 relays)", m1000, 2_000_000),
        ("relay  n=35   (630 relays)", r35, 200_000),
        ("numpy  n=35   (630 relays)", None, 4_000),
    ]
    # warm-up: compile (or load from the cache) and check the evaluators agree
    u_chk = test_input(4_000)
    y_fast, y_relay = m35.apply(u_chk), r35.apply(u_chk)
    y_np = numpy_per_sample(r35, u_chk)
    m1000.apply(u_chk[:10])
    d_relay, d_np = np.abs(y_fast - y_relay).max(), np.abs(y_fast - y_np).max()
    print(f"agreement n=35: |fast-relay| {d_relay:.1e}, |fast-numpy| {d_np:.1e}")
    print(f"n=1000 model (table {(1001**2 * 8) / 1e6:.0f} MB) built in {build:.2f} s")

    rates = {}
    for name, model, n_samples in cases:
        u = test_input(n_samples)
        if model is None:
            rates[name] = median_rate(lambda u=u: numpy_per_sample(r35, u), n_samples, repeats)
        else:

            def run(model=model, u=u):
                model.reset()
                model.apply(u)

            rates[name] = median_rate(run, n_samples, repeats)
        rate = rates[name]
        print(f"{name:32s} {rate:14,.0f} samples/s  {rate / FS:12,.1f} x real time at 2 kHz")
    fast, numpy_rate = rates[cases[0][0]], rates[cases[3][0]]
    print(f"fast / numpy at n=35: {fast / numpy_rate:,.0f}x (target >= 100x)")
    print(f"fast at n=1000: {rates[cases[1][0]] / FS:,.0f}x real time (target >= 1000x)")


MESH_PROBE = """
import gc, sys, tracemalloc
import numpy as np
from msmctl.blocks.hysteresis import Preisach
from msmctl.blocks.hysteresis.preisach import grid_density, grid_thresholds
Preisach.grid(10)  # compile the table kernel first
gc.collect()
tracemalloc.start()
if sys.argv[1] == "msmctl":
    m = Preisach.grid(3000, density="random", seed=0)
else:  # the plain numpy way: copies of the mesh, unique's inverse, add.at, cumsum, concat
    a = np.linspace(4.99, 0.001, 3000)
    b = np.linspace(0.001, 4.99, 3000)
    ia = np.repeat(np.arange(3000), np.arange(3000, 0, -1))
    ib = np.concatenate([np.arange(3000 - i) for i in range(3000)])
    alpha, beta = a[ia].copy(), b[ib].copy()
    w = 1e-9 + (1.0 - 1e-9) * np.random.default_rng(0).random(alpha.size)
    w = w / w.sum()
    keep = (alpha.copy(), beta.copy(), w.copy(), -np.ones(alpha.size))
    del a, b, ia, ib, alpha, beta, w
    avals, ra = np.unique(keep[0], return_inverse=True)
    bvals, rb = np.unique(keep[1], return_inverse=True)
    cell = np.zeros((avals.size + 1, bvals.size + 1))
    np.add.at(cell, (ra + 1, rb + 1), keep[2])
    table = cell.cumsum(axis=0).cumsum(axis=1)
    pf = np.concatenate([np.zeros(5), table.ravel(), avals, bvals])
    m = (keep, pf, ra.astype(np.int64), rb.astype(np.int64))
    del cell, table, avals, bvals, ra, rb
cur, peak = tracemalloc.get_traced_memory()
print(cur, peak)
"""


def mesh_memory() -> None:
    """Peak vs kept memory of an n = 3000 mesh build, msmctl's and the plain numpy way."""
    for how in ("msmctl", "numpy"):
        cur, peak = (
            int(v)
            for v in subprocess.run(
                [sys.executable, "-c", MESH_PROBE, how], capture_output=True, text=True, check=True
            ).stdout.split()
        )
        print(
            f"n=3000 mesh (4,501,500 relays), {how:6s} build: kept {cur / 2**20:5.0f} MiB, "
            f"peak {peak / 2**20:5.0f} MiB, peak / kept {peak / cur:.2f} (target <= 1.3)"
        )


if __name__ == "__main__":
    main()
