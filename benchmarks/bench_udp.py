"""UDP backend over loopback: 60 s at 2 kHz against the target emulator in its own process.

Prints deadline misses (% of samples whose command left more than half a period after the
sample arrived), p50/p99/max loop latency (us, SAMPLE received -> COMMAND sent), and lost,
late and out-of-order datagrams. Targets on this machine: misses < 0.1 %, p99 < 250 us.

    .venv/bin/python benchmarks/bench_udp.py [--seconds 60] [--fs 2000] [--timeout-periods 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from msmctl.backends.target import TargetProcess
from msmctl.backends.udp import PIStandIn, run_udp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fs", type=float, default=2000.0)
    ap.add_argument(
        "--timeout-periods",
        type=float,
        default=5.0,
        help="host silence timeout; on a shared machine one 2.5 ms stall ends a 5-period run",
    )
    args = ap.parse_args()
    fs = args.fs
    n = round(fs * args.seconds)
    t = np.arange(n) / fs
    r = 1e-4 + 5e-5 * np.sin(2 * np.pi * 1.0 * t)  # 1 Hz sine around 0.1 mm
    # STAND-IN controller and plant until msmctl.blocks.loop's step functions exist
    with TargetProcess(max_runs=1, idle_timeout=args.seconds + 30) as tp:
        t0 = time.perf_counter()
        res = run_udp(
            ("127.0.0.1", tp.port), r, fs, PIStandIn(fs=fs), key=tp.key,
            timeout_periods=args.timeout_periods
        )
        wall = time.perf_counter() - t0
        runs = tp.join(30.0)
    m = res.metrics
    st = runs[0].stats if runs else None
    print(f"run: {res.status} {res.reason}".rstrip())
    print(f"{args.seconds:g} s at {fs:g} Hz over loopback, wall {wall:.2f} s")
    print(f"samples            {int(m['n_received'])} of {int(m['n_samples'])} received")
    print(
        f"deadline misses    {int(m['deadline_misses'])} "
        f"({100 * m['deadline_miss_ratio']:.3f} %, deadline {m['deadline'] * 1e6:.0f} us)"
    )
    print(
        f"loop latency (us)  p50 {m['latency_p50'] * 1e6:.1f}  p99 {m['latency_p99'] * 1e6:.1f}"
        f"  max {m['latency_max'] * 1e6:.1f}"
    )
    print(
        f"datagrams          lost {int(m['lost'])}  late {int(m['late'])}  "
        f"out of order {int(m['out_of_order'])}  malformed {int(m['malformed'])}"
    )
    if st is not None:
        print(
            f"target             late commands {st.late_commands}  overruns {st.overruns}  "
            f"watchdog trips {st.watchdog_trips}"
        )


if __name__ == "__main__":
    main()
