"""Cold compile time of the thesis closed loop, with and without msmctl's inliner patch.

Each compile runs in a fresh process with numba's disk cache off, so nothing is loaded:
the blocks of ``bench_loop.blocks()`` (mode both, 630-relay fast Preisach feedforward,
staircase plant, delay, G, F, PI) and one 0.1 s ``run_closed_loop``, timed from the first
call (the compile) to its return. ``MSMCTL_NUMBA_INLINE_PATCH=0`` leaves numba's inliner
as it is (it copies an inlined callee's IR once per block, each time with the whole scope;
see ``msmctl/_numba.py``). The two kinds alternate, so load on the shared machine hits
both alike; the compiled assembly of both is compared (must be identical).

Run: ``.venv/bin/python benchmarks/bench_compile.py [REPEATS] [--write-results]``
(default 3 repeats). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from _results import add_results_option, recorded

CHILD = """\
import hashlib, json, sys, time
sys.path.insert(0, {bench!r})
import numpy as np
from bench_loop import blocks, reference
from msmctl._numba import _INLINER
from msmctl.blocks import loop
plant, ctrl, sensor = blocks()
r = reference(200)
t0 = time.perf_counter()
loop.run_closed_loop(plant, ctrl, r, sensor.noise(r.size, seed=1), 0.0)
dt = time.perf_counter() - t0
asm = "".join(a for k in loop._KERNELS.values() for a in k.inspect_asm().values())
print(json.dumps({{"s": dt, "patched": _INLINER["patched"],
                  "asm": hashlib.sha256(asm.encode()).hexdigest()[:16]}}))
"""


def compile_once(patch: bool) -> dict:
    env = {**os.environ, "MSMCTL_NUMBA_INLINE_PATCH": "1" if patch else "0"}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("MSMCTL_NUMBA_CACHE", None)
    code = CHILD.format(bench=str(Path(__file__).resolve().parent))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    """Parse the arguments, run the benchmark, write the results if asked."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("repeats", type=int, nargs="?", default=3)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_compile",
        "cold compile of the thesis loop, inliner patch on and off",
        args.write_results,
    ):
        run(args.repeats)


def run(repeats: int) -> None:
    """Alternate patched and plain cold compiles; print each and the medians."""
    runs: dict[bool, list[dict]] = {True: [], False: []}
    for i in range(repeats):
        for patch in (True, False):
            res = compile_once(patch)
            runs[patch].append(res)
            print(
                f"repeat {i + 1}: patch {'on ' if patch else 'off'} "
                f"{res['s']:6.1f} s (applied: {res['patched']})",
                flush=True,
            )
    on = statistics.median(r["s"] for r in runs[True])
    off = statistics.median(r["s"] for r in runs[False])
    same = {r["asm"] for r in runs[True] + runs[False]}
    print(
        f"thesis loop, cold compile + 0.1 s run, median of {repeats}: patch on {on:.1f} s, "
        f"off {off:.1f} s ({off / on:.1f}x); assembly identical: {len(same) == 1}"
    )


if __name__ == "__main__":
    main()
