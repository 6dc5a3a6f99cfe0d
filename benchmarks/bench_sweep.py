"""Sweep scaling: a 24-run closed-loop sweep, 1 vs 2 workers, local pool and Dask.

Each run is a 50 s tracking run at 2 kHz with 900 feedforward substeps per sample, so
that a run computes for long enough (about a second) that the local pool's start-up does
not dominate; the script prints the computation per run it got. Every
configuration writes into a fresh directory, so nothing is cached; the numba disk cache is
on (as in the CLI) and warmed by a 2-worker sweep first. Prints wall times and speed-ups; run
it on an otherwise idle machine::

    .venv/bin/python benchmarks/bench_sweep.py [--runs 24] [--duration 50] [--substeps 900]
        [--write-results]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import yaml
from _results import add_results_option, recorded


def spec(runs: int, duration: float, substeps: int) -> dict:
    return {
        "schema_version": 1,
        "name": "bench_sweep",
        "kind": "tracking",
        "seed": 0,
        "sim": {"fs": 2000.0, "duration": duration},
        "window": [duration - 4, duration - 2],
        "reference": {
            "type": "sine",
            "units": "m",
            "amplitude": 1.1e-4,
            "offset": 1.1e-4,
            "frequency": 0.5,
            "phase": -1.5707963267948966,
        },
        "controller": {"mode": "both", "feedforward": {"substeps": substeps}},
        "grid": {"seed": list(range(runs))},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--duration", type=float, default=50.0)
    ap.add_argument("--substeps", type=int, default=900)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_sweep", "sweep scaling, 1 vs 2 workers, local pool and Dask", args.write_results
    ):
        run(args)


def run(args: argparse.Namespace) -> None:
    """Time the sweep in each configuration and print the table."""

    from distributed import LocalCluster

    from msmctl._numba import enable_cache
    from msmctl.runner.execute import prepare
    from msmctl.runner.pool import run_sweep

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(yaml.safe_dump(spec(args.runs, args.duration, args.substeps)))
        runs = prepare(path)
        # as the CLI does: the disk cache on, so spawned workers load the kernels instead of
        # compiling them; warm it from the pool itself, so no configuration pays compilation
        enable_cache()
        run_sweep(runs[:2], Path(tmp) / "warm", workers=2)
        times: dict[str, float] = {}
        per_run = []
        for workers in (1, 2):
            start = time.perf_counter()
            res = run_sweep(runs, Path(tmp) / f"local{workers}", workers=workers)
            times[f"local {workers}"] = time.perf_counter() - start
            per_run += [r.timing["wall_s"] for r in res.runs]
            assert all(r.status == "completed" and not r.cached for r in res.runs)
        for workers in (1, 2):
            with LocalCluster(
                processes=True,
                host="127.0.0.1",
                n_workers=workers,
                threads_per_worker=1,
                dashboard_address=None,
            ) as cluster:
                # workers import msmctl and load the kernels on their first task: warm up
                run_sweep(
                    runs[:workers],
                    Path(tmp) / f"warmdask{workers}",
                    scheduler=cluster.scheduler_address,
                )
                start = time.perf_counter()
                res = run_sweep(
                    runs, Path(tmp) / f"dask{workers}", scheduler=cluster.scheduler_address
                )
                times[f"dask {workers}"] = time.perf_counter() - start
            assert all(r.status == "completed" and not r.cached for r in res.runs)
    print(
        f"{args.runs} runs, {args.duration:g} s at 2 kHz, {args.substeps} substeps; "
        f"computation per run {min(per_run):.2f}..{max(per_run):.2f} s "
        f"(mean {sum(per_run) / len(per_run):.2f} s)"
    )
    for name, t in times.items():
        print(f"  {name:<8} worker(s): {t:7.1f} s wall")
    for kind in ("local", "dask"):
        print(f"  speed-up {kind} 1 -> 2 workers: {times[f'{kind} 1'] / times[f'{kind} 2']:.2f}x")


if __name__ == "__main__":
    main()
