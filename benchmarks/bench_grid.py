"""Per-run overhead of ``msmctl run`` against the grid size: 100 vs 1,600 grid points.

Each grid point is a 10-sample hysteresis run (its computation is negligible), so the wall
time per run is msmctl's own overhead: expanding the grid, the progress bar, the output
directory's index, writing one HDF5 file. Both sizes run in this process through the CLI
(progress bar included), alternating, each into a fresh directory; medians of ``--repeat``.
The goal (issue "closed loop at the speed of its arithmetic"): the per-run overhead at
1,600 points within 1.2x of that at 100.

    .venv/bin/python benchmarks/bench_grid.py [--repeat 3] [--small 100] [--large 1600]
        [--write-results]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import yaml
from _results import add_results_option, recorded


def spec(points: int) -> dict:
    return {
        "schema_version": 1,
        "name": "bench_grid",
        "kind": "hysteresis",
        "sim": {"fs": 2000.0, "duration": 0.005},
        "model": {"type": "piecewise"},
        "input": {"type": "sine", "units": "A", "amplitude": 2.5, "offset": 2.5, "frequency": 1.0},
        "grid": {"seed": list(range(points))},
    }


def per_run(points: int, root: Path) -> float:
    """Seconds per run of one ``msmctl run`` over a ``points``-point grid."""
    from typer.testing import CliRunner

    from msmctl.cli.app import app

    path = root / f"grid{points}.yaml"
    path.write_text(yaml.safe_dump(spec(points)))
    out = Path(tempfile.mkdtemp(dir=root))
    t0 = time.perf_counter()
    res = CliRunner().invoke(app, ["run", str(path), "--out", str(out)])
    wall = time.perf_counter() - t0
    if res.exit_code != 0:
        raise SystemExit(res.output[-2000:])
    assert len(list(out.glob("*.h5"))) == points
    return wall / points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--small", type=int, default=100)
    ap.add_argument("--large", type=int, default=1600)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_grid", "msmctl run's per-run overhead against the grid size", args.write_results
    ):
        run(args)


def run(args: argparse.Namespace) -> None:
    """Time both grid sizes, alternating, and print the table."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        per_run(10, root)  # warm-up: imports, numba compile or cache load
        small, large = [], []
        for _ in range(args.repeat):
            small.append(per_run(args.small, root))
            large.append(per_run(args.large, root))
    s, lg = statistics.median(small), statistics.median(large)
    print(f"msmctl run, per-run wall time (median of {args.repeat}, alternating):")
    print(
        f"  {args.small:>5} grid points: {s * 1e3:.2f} ms per run  "
        f"(all: {', '.join(f'{v * 1e3:.2f}' for v in small)})"
    )
    print(
        f"  {args.large:>5} grid points: {lg * 1e3:.2f} ms per run  "
        f"(all: {', '.join(f'{v * 1e3:.2f}' for v in large)})"
    )
    print(f"  ratio {args.large}/{args.small}: {lg / s:.2f} (goal: at most 1.2)")


if __name__ == "__main__":
    main()
