"""UDP backend over loopback: 60 s at 2 kHz against the target emulator in its own process,
protocol version 2 (HMAC-SHA256 on every datagram, both ways).

The thesis loop on both sides: the host runs the spec's controller (F, PI, feedforward with
the staircase model, limiter: ``msmctl.blocks.loop``'s step function) and the emulator the
thesis actuator (staircase + normalised G + 2 ms delay + 8 um laser). Prints deadline
misses (% of samples whose command left more than half a period after the sample arrived),
p50/p99/max loop latency (us, SAMPLE received -> COMMAND sent, MAC check and MAC of the
answer included), lost, late, out-of-order and unauthenticated datagrams, the target's
overruns and watchdog trips, and the cost of one MAC. Targets on this machine: misses
< 0.1 %, p99 < 250 us. A benchmark, not a test: the machine is shared; quote medians.

    .venv/bin/python benchmarks/bench_udp.py [--seconds 60] [--repeat 1] [--timeout-periods 200]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from msmctl.backends import protocol as proto
from msmctl.backends.realtime import realtime_priority
from msmctl.backends.target import TargetProcess
from msmctl.backends.udp import LoopController, run_udp
from msmctl.build import build_blocks, emulator_plant
from msmctl.resources import resolve_spec_path
from msmctl.safety import HOST_TIMEOUT_PERIODS
from msmctl.spec import load_runs

SPEC = "experiments/thesis/table5_3_tracking.yaml"


def _mac_cost_us(n: int = 20_000) -> float:
    codec = proto.Codec(bytes(32), 1, 2)
    data = codec.sample(1, 2, 3, 4, 1e-4, 1.0)
    t0 = time.perf_counter()
    for _ in range(n):
        codec.decode(data)
    return (time.perf_counter() - t0) / n * 1e6


def bare_loop_stalls(seconds: float, fs: float = 2000.0) -> tuple[float, int]:
    """The machine alone: a plain Python loop paced at ``fs`` as the target paces its ticks
    (sleep, then spin the last 100 us; real-time priority where allowed), no sockets, no
    msmctl. Returns its largest lateness (s) and how many ticks were more than one period
    late: stalls of the machine itself, which no loop on it can beat."""
    period = int(1e9 / fs)
    late_max, late_ticks = 0, 0
    with realtime_priority():
        t0 = time.perf_counter_ns()
        for k in range(int(seconds * fs)):
            due = t0 + k * period
            rest = due - time.perf_counter_ns() - 100_000
            if rest > 0:
                time.sleep(rest * 1e-9)
            while time.perf_counter_ns() < due:
                pass
            late = time.perf_counter_ns() - due
            late_max = max(late_max, late)
            late_ticks += late > period
    return late_max * 1e-9, late_ticks


def one_run(seconds: float, timeout_periods: float) -> dict[str, float]:
    """One run of the thesis loop; its figures."""
    spec_path = resolve_spec_path(SPEC)
    run = next(r for r in load_runs(spec_path, [f"sim.duration={seconds}",
                                                f"window=[0,{seconds}]",
                                                "controller.mode=both"]))
    spec = run.spec
    fs = spec.sim.fs
    n = spec.sim.n_samples
    t = np.arange(n) / fs
    r = 1.1e-4 + 1.1e-4 * np.sin(2 * np.pi * 0.5 * t)  # Table 5.3's 0.22 mm sine
    _, controller, _ = build_blocks(spec)
    host = LoopController(controller)
    host.reset()  # compile the controller's step before the target starts waiting
    with TargetProcess(plant=emulator_plant(str(spec_path)), max_runs=1,
                       idle_timeout=seconds + 60) as tp:
        t0 = time.perf_counter()
        res = run_udp(("127.0.0.1", tp.port), r, fs, host, key=tp.key,
                      limits=(controller.u_lo, controller.u_hi),
                      timeout_periods=timeout_periods)
        wall = time.perf_counter() - t0
        runs = tp.join(30.0)
    m = dict(res.metrics)
    st = runs[0].stats if runs else None
    m.update(wall=wall, status=res.status, reason=res.reason,
             overruns=st.overruns if st else float("nan"),
             watchdog_trips=st.watchdog_trips if st else float("nan"),
             late_commands=st.late_commands if st else float("nan"),
             target_mac_failures=st.mac_failures if st else float("nan"))
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=1, help="runs; medians are printed")
    ap.add_argument("--bare-seconds", type=float, default=10.0,
                    help="seconds of the bare paced loop before each run (0: none)")
    ap.add_argument("--timeout-periods", type=float, default=float(HOST_TIMEOUT_PERIODS),
                    help="the host's patience (default the CLI's)")
    args = ap.parse_args()
    print(f"protocol version {proto.VERSION}, {proto.SIZE}-byte datagrams, "
          f"HMAC-SHA256/{8 * proto.MAC_SIZE} on every datagram: "
          f"{_mac_cost_us():.2f} us per MAC check (median of 1)")
    results = []
    for i in range(args.repeat):
        if args.bare_seconds > 0:
            worst, ticks = bare_loop_stalls(args.bare_seconds)
            print(f"machine alone before run {i + 1} (bare Python 2 kHz loop, no msmctl, "
                  f"{args.bare_seconds:g} s): largest lateness {worst * 1e3:.1f} ms, "
                  f"{ticks} ticks more than a period late")
        m = one_run(args.seconds, args.timeout_periods)
        results.append(m)
        print(f"run {i + 1}: {m['status']} {m['reason']}".rstrip()
              + f", {args.seconds:g} s in {m['wall']:.2f} s wall; samples "
              f"{int(m['n_received'])}/{int(m['n_samples'])}, misses "
              f"{100 * m['deadline_miss_ratio']:.3f} %, p50 {m['latency_p50'] * 1e6:.1f} us, "
              f"p99 {m['latency_p99'] * 1e6:.1f} us, max {m['latency_max'] * 1e6:.0f} us; "
              f"lost {int(m['lost'])}, late {int(m['late'])}, out of order "
              f"{int(m['out_of_order'])}, MAC failures {int(m['mac_failures'])}; target: "
              f"overruns {m['overruns']}, watchdog trips {m['watchdog_trips']}, late "
              f"commands {m['late_commands']}")

    def med(key: str, scale: float = 1.0) -> float:
        return statistics.median(float(m[key]) * scale for m in results)

    done = sum(m["status"] == "ok" for m in results)
    print(f"{done} of {len(results)} runs completed")
    print(f"median over {len(results)}: deadline misses {med('deadline_miss_ratio', 100):.3f} "
          f"% (deadline {results[0]['deadline'] * 1e6:.0f} us), latency p50 "
          f"{med('latency_p50', 1e6):.1f} us, p99 {med('latency_p99', 1e6):.1f} us, max "
          f"{med('latency_max', 1e6):.0f} us; target overruns {med('overruns'):.0f}, "
          f"watchdog trips {med('watchdog_trips'):.0f} per {args.seconds:g} s")
    print(f"spec: {Path(SPEC)} (mode both, 0.22 mm sine)")


if __name__ == "__main__":
    main()
