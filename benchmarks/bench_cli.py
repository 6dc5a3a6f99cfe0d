"""The CLI against its kernel, in one run on one machine: every figure beside the kernel
time of the same work and the import floor ``python -c "import numpy, numba, h5py"``.

* ``msmctl --help``, ``msmctl validate`` (Table 5.3, its derived values cached);
* ``msmctl run`` of Table 5.3 (six 50 s runs) into an empty folder, warm (numba's cache
  and the derived values in place) and cold (a fresh cache root: every kernel compiled);
* a grid of 100 2-s tracking runs (Table 5.3's mode ``both``, seeds 0-99) in one process;
* the realtime factors of five ``msmctl run``s of Table 5.4's feedback runs, and of Table
  5.3's mode-``both`` runs (compare with ``bench_loop.py``'s figure for that loop).

Wall times are of whole processes (``time.perf_counter`` around ``subprocess.run``);
kernel times are the runs' own ``kernel_s`` from ``--json``. Medians of ``REPEATS``, the
commands interleaved, so load on a shared machine hits all of them alike. The report
commands are another engineer's; they are not timed here.

Run: ``.venv/bin/python benchmarks/bench_cli.py [--quick] [--write-results]``. Not a test:
figures depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _results import add_results_option, recorded

ROOT = Path(__file__).resolve().parents[1]
#: the directory the commands run in (``python -m msmctl`` imports msmctl from there first):
#: set ``BENCH_CLI_CWD`` to a copy of an older tree, with ``PYTHONPATH`` pointing at it,
#: for the figures before a change
CWD = Path(os.environ.get("BENCH_CLI_CWD", ROOT))
MSMCTL = [sys.executable, "-m", "msmctl"]
TABLE_5_3 = ROOT / "experiments" / "thesis" / "table5_3_tracking.yaml"
TABLE_5_4 = ROOT / "experiments" / "thesis" / "table5_4_energy.yaml"
REPEATS = 5
GRID_RUNS = 100

#: Table 5.3's mode-both loop on a 100-point grid of seeds, 2 s each
GRID_SPEC = f"""\
schema_version: 1
name: bench_cli_grid
kind: tracking
seed: 0
sim: {{fs: 2000.0, duration: 2.0}}
plant: {{include: plant/thesis_actuator.yaml}}
sensor: {{include: sensor/ideal.yaml}}
controller: {{include: controller/thesis_pi.yaml, mode: both}}
reference: {{include: references/sine_0_22mm.yaml}}
window: [1.0, 2.0]
grid:
  seed: {list(range(GRID_RUNS))}
"""


def timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, str]:
    """Seconds a command takes as a whole process, and its stdout."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=CWD, check=False)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(map(str, cmd))}: exit {proc.returncode}: {proc.stderr[-1500:]}"
        )
    return dt, proc.stdout


def run_json(
    spec: Path, out: Path, env: dict[str, str] | None = None, sets: tuple[str, ...] = ()
) -> tuple[float, list[dict]]:
    """``msmctl run --json`` into an empty ``out``: (process seconds, the runs)."""
    shutil.rmtree(out, ignore_errors=True)
    extra = [a for s in sets for a in ("--set", s)]
    dt, stdout = timed([*MSMCTL, "run", str(spec), "--out", str(out), "--json", *extra], env)
    return dt, json.loads(stdout)["runs"]


def kernel_s(runs: list[dict]) -> float:
    """The runs' kernel seconds (an older msmctl without ``timing``: its chunk loop's
    ``wall_time_s``)."""
    return sum(
        float(r["timing"]["kernel_s"]) if "timing" in r else float(r["metrics"]["wall_time_s"])
        for r in runs
    )


def med(values: list[float]) -> float:
    return statistics.median(values)


def main() -> None:
    """Parse the arguments, run the benchmark, write the results if asked."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repeats instead of 5")
    add_results_option(ap)
    args = ap.parse_args()
    with recorded("bench_cli", "the CLI around its kernel", args.write_results):
        run(3 if args.quick else REPEATS)


def run(repeats: int) -> None:
    """Time every command, interleaved, and print one line each."""
    work = Path(tempfile.mkdtemp(prefix="bench_cli-"))
    env = dict(os.environ)
    try:
        run_json(TABLE_5_3, work / "warm-up", env)  # numba's cache and the derived values
        floor, helps, validates, warm, warm_kernel, warm_both_rf = [], [], [], [], [], []
        for _ in range(repeats):
            floor.append(timed([sys.executable, "-c", "import numpy, numba, h5py"])[0])
            helps.append(timed([*MSMCTL, "--help"])[0])
            validates.append(timed([*MSMCTL, "validate", str(TABLE_5_3)])[0])
            dt, runs = run_json(TABLE_5_3, work / "warm", env)
            warm.append(dt)
            warm_kernel.append(kernel_s(runs))
            warm_both_rf += [
                r["metrics"]["realtime_factor"]
                for r in runs
                if r["params"].get("controller.mode") == "both"
            ]
        f = med(floor)
        print(
            f"one run, {repeats} interleaved repeats, medians; import floor "
            f"(python -c 'import numpy, numba, h5py') {f:.3f} s"
        )
        print(f"  msmctl --help                 {med(helps):7.3f} s   (goal <= 0.3 s)")
        print(f"  msmctl validate Table 5.3     {med(validates):7.3f} s")
        w, k = med(warm), med(warm_kernel)
        print(
            f"  msmctl run Table 5.3, warm    {w:7.3f} s   = floor + {w - f:.3f} s (goal "
            f"<= floor + 0.35 s); its kernels {k * 1e3:.1f} ms: {(w - f) / k:.0f}x the "
            f"kernels above the floor"
        )

        # cold: a fresh cache root, every kernel compiled and every derived value computed
        cold_env = {**env, "XDG_CACHE_HOME": str(work / "cold-cache")}
        cold_env.pop("NUMBA_CACHE_DIR", None)
        cold_env.pop("MSMCTL_NUMBA_CACHE", None)
        dt, runs = run_json(TABLE_5_3, work / "cold", cold_env)
        loads = sum(float(r.get("timing", {}).get("load_s", 0.0)) for r in runs)
        print(
            f"  msmctl run Table 5.3, cold    {dt:7.3f} s   (once; kernels loaded or "
            f"compiled in {loads:.2f} s, the kernels ran {kernel_s(runs) * 1e3:.1f} ms)"
        )

        # a grid of short runs in one process
        spec = work / "grid.yaml"
        spec.write_text(GRID_SPEC)
        configs = ROOT / "configs"
        grid_env = {**env, "MSMCTL_CONFIGS": str(configs)}
        run_json(spec, work / "grid", grid_env)  # the grid's derived values, once
        grids, grid_kernels = [], []
        for _ in range(max(1, repeats - 2)):
            dt, runs = run_json(spec, work / "grid", grid_env)
            assert len(runs) == GRID_RUNS
            grids.append(dt - f)
            grid_kernels.append(kernel_s(runs))
        g, gk = med(grids), med(grid_kernels)
        goal = 3 * gk + 0.010 * GRID_RUNS
        print(
            f"  grid of {GRID_RUNS} 2-s runs      {g:7.3f} s above the floor "
            f"({g / GRID_RUNS * 1e3:.1f} ms a run); kernels {gk * 1e3:.1f} ms; goal "
            f"<= 3 x kernels + 10 ms a run = {goal:.3f} s"
        )

        # the realtime factor, process to process
        per_process = []
        for _ in range(5):
            _, runs = run_json(TABLE_5_4, work / "t54", env)
            per_process.append(
                [
                    r["metrics"]["realtime_factor"]
                    for r in runs
                    if r["params"].get("controller.mode") == "feedback"
                ]
            )
        allrf = [v for p in per_process for v in p]
        print("  Table 5.4 feedback runs, realtime factor in five processes (first run first):")
        for i, p in enumerate(per_process):
            print(f"    process {i + 1}: " + ", ".join(f"{v:,.0f}x" for v in p))
        print(f"    max / min over all {len(allrf)}: {max(allrf) / min(allrf):.2f} (goal <= 1.5)")
        print(
            f"  Table 5.3 mode-both runs, realtime factor: median "
            f"{med(warm_both_rf):,.0f}x (min {min(warm_both_rf):,.0f}x, max "
            f"{max(warm_both_rf):,.0f}x); compare bench_loop.py's thesis loop"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
