"""Throughput of the online recursive NNLS identifier (``method: rls``) beside the existing
recursive identifiers, in the same run, on the Fig. 4.8 data (actuator staircase through
normalised G + 2 ms delay + 8 um noise + 10 Hz filter, 140 s at 2 kHz).

Run: ``.venv/bin/python benchmarks/bench_online_identifier.py [--repeat 5]
[--write-results]``. Not a test: the figures depend on the machine. Issue 14's goal: the
refined identifier in its <= 5 um configuration at least 200x real time at 2 kHz (at most
2.5 us per sample on average). Compilation is excluded (a warm-up run first); the figures
are medians of repeats.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _results import add_results_option, recorded

from msmctl.blocks.hysteresis import PiecewiseActuator
from msmctl.build import make_path, mesh_thresholds
from msmctl.identification import (
    FilteredPreisachIdentifier,
    RecursiveNNLSIdentifier,
    RecursivePreisachIdentifier,
)
from msmctl.identification.measurement import fig4_8_inputs, measure
from msmctl.thesis import LASER_NOISE_STD_M, SENSOR_FILTER_HZ

FS = 2000.0


def _median_seconds(make, u, y, repeat: int) -> float:
    make().fit(u[:2000], y[:2000])  # compile / warm up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        make().fit(u, y)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    """Parse the arguments, run the benchmark, write the results if asked."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_online_identifier", "the online identifiers on the Fig. 4.8 data", args.write_results
    ):
        run(args.repeat)


def run(repeat: int = 5) -> None:
    """Time each identifier configuration, one line each."""
    true = PiecewiseActuator()
    u = fig4_8_inputs(FS, 3)["rich"]
    y = measure(
        true, u, FS, dynamics=True, noise_std=LASER_NOISE_STD_M, filter_hz=SENSOR_FILTER_HZ, seed=3
    )["y"]
    path = make_path(FS, True, SENSOR_FILTER_HZ)
    a, b = mesh_thresholds({"n": 35})
    cases = {
        "rls, n = 35 (630 relays), step 10, cd_steps 2": lambda: RecursiveNNLSIdentifier(
            a, b, path
        ),
        "rls, n = 35, step 20, cd_steps 1": lambda: RecursiveNNLSIdentifier(
            a, b, path, step=20, cd_steps=1
        ),
        "recursive NLMS with filtered regressors (method recursive), n = 35": lambda: (
            FilteredPreisachIdentifier(a, b, path, gain=0.05, eps=10.0)
        ),
        "plain recursive (eqs. 4.1-4.6, no path), n = 35": lambda: RecursivePreisachIdentifier(
            a, b, gain=0.05
        ),
        "rls refined online, unwhitened rows (the first <= 5 um configuration: refine 4 "
        "after 20 s, cd_steps 8)": lambda: RecursiveNNLSIdentifier(
            a, b, path, cd_steps=8, refine=4, refine_after=40000
        ),
        "rls refined online, whitened rows (fig4_8_online.yaml, the <= 5 um configuration: "
        "refine 4 after 20 s, prefilter sensor, cd_steps 2)": lambda: RecursiveNNLSIdentifier(
            a, b, path, cd_steps=2, refine=4, refine_after=40000, prefilter="sensor"
        ),
    }
    print(f"{u.size / FS:.0f} s at {FS:.0f} Hz, medians of {repeat} runs")
    for name, make in cases.items():
        rep = repeat if "refined" not in name else max(3, repeat // 2)
        sec = _median_seconds(make, u, y, rep)
        print(
            f"{name}: {u.size / sec / 1e6:.3f} M samples/s, "
            f"{u.size / FS / sec:,.0f}x real time, {sec / u.size * 1e6:.2f} us per sample"
        )


if __name__ == "__main__":
    main()
