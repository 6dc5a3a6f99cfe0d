"""Identification throughput: the online identifiers at 630 relays (real-time factor), the
filtered relay regressors with and without flushing subnormal filter states (the plain
reference, same run), and the offline NNLS fit of Fig. 4.8 (staircase actuator through G,
delay, noise and F; 140 s record, every 20th sample a row) at n = 35 and 70: time and
peak traced memory, BVLS on the full matrix (the default) beside the QR-reduced one, and
the refined fit with both.

Run: ``.venv/bin/python benchmarks/bench_identification.py [--direct-70] [--write-results]``
(``--direct-70`` also runs the full-matrix BVLS at n = 70: minutes). Not a test: the
figures depend on the machine. Compilation is excluded (a warm-up run first).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np
from _results import add_results_option, recorded

from msmctl._numba import njit
from msmctl.blocks.hysteresis import PiecewiseActuator, Preisach
from msmctl.blocks.hysteresis._kernels import relay_rule
from msmctl.blocks.lti import lti_step_rows
from msmctl.build import make_path, mesh_thresholds
from msmctl.identification import (
    FilteredPreisachIdentifier,
    PreisachNNLS,
    RecursivePreisachIdentifier,
    RefinedPreisachNNLS,
)
from msmctl.identification.measurement import fig4_2_inputs, fig4_8_inputs, measure
from msmctl.identification.path import filtered_relay_regressors
from msmctl.identification.relays import relay_groups

FS = 2000.0


def _rate(make, u, y, repeat=3):
    make().fit(u[:2000], y[:2000])  # compile / warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        make().fit(u, y)
        best = min(best, time.perf_counter() - t0)
    return (u.size / FS) / best


def fig4_8_record():
    """``(u, y, path)``: the rich excitation of Fig. 4.8 measured through the thesis's chain."""
    u = fig4_8_inputs(FS, seed=3)["rich"]
    y = measure(PiecewiseActuator(), u, FS, dynamics=True, noise_std=8e-6, filter_hz=10.0, seed=3)[
        "y"
    ]
    return u, y, make_path(FS, dynamics=True, filter_hz=10.0)


@njit
def plain_regressors(alpha, beta, state, A, B, C, D, dc, delay, u, step, out):
    """The regressors as first written: every relay's filter stepped every sample."""
    L, n = alpha.shape[0], A.shape[0]
    g0 = state.copy()
    x = np.zeros((L, n))
    xn = np.zeros(n)
    vin = np.zeros(L)
    y = np.zeros(L)
    buf = np.zeros((max(delay, 1), L))
    p = 0
    r = 0
    for k in range(u.shape[0]):
        for i in range(L):
            relay_rule(state, i, alpha[i], beta[i], u[k])
            v = state[i] - g0[i]
            if delay > 0:
                tmp = buf[p, i]
                buf[p, i] = v
                v = tmp
            vin[i] = v
            y[i] = -0.0
        lti_step_rows(A, B, C, D, x, xn, vin, y)
        if k % step == 0:
            for i in range(L):
                out[r, i] = y[i] + dc * g0[i]
            r += 1
        if delay > 0:
            p += 1
            if p == delay:
                p = 0


def regressors(u, path) -> None:
    """Filtered regressors of the n = 35 mesh's switched relays: msmctl's (subnormals
    flushed, settled relays skipped), without the flush, and the plain first version."""
    a, b = mesh_thresholds({"n": 35, "lo": 0.001, "hi": 4.99})
    rep, _, sw = relay_groups(a, b, u)
    cols = rep[sw[rep]]
    a, b = a[cols], b[cols]
    st = np.where(u[0] <= b, -1.0, np.where(u[0] >= a, 1.0, -1.0))

    def plain(uu):
        out = np.empty(((uu.size + 19) // 20, a.size))
        plain_regressors(
            a, b, st.copy(), path.A, path.B, path.C, path.D, path.dc_gain(), path.delay, uu, 20, out
        )
        return out

    runs = {
        "plain first version": plain,
        "msmctl, no flush": lambda uu: filtered_relay_regressors(a, b, uu, path, 20, flush=0.0),
        "msmctl": lambda uu: filtered_relay_regressors(a, b, uu, path, 20),
    }
    times, out = {}, {}
    for run in runs.values():
        run(u[:100])  # compile
    for _ in range(2):  # alternated: load on the shared machine hits all alike
        for name, run in runs.items():
            t0 = time.perf_counter()
            out[name] = run(u)
            times.setdefault(name, []).append(time.perf_counter() - t0)
    print(f"filtered regressors, {a.size} relays x {u.size:,} samples, min of 2:")
    base = min(times["plain first version"])
    for name, t in times.items():
        print(
            f"  {name:20s} {min(t):6.2f} s  {min(t) / (u.size * a.size) * 1e9:6.1f} "
            f"ns/relay-sample  {base / min(t):5.1f}x  byte-identical to the plain: "
            f"{out[name].tobytes() == out['plain first version'].tobytes()}"
        )


def nnls(u, y, path, n: int, solver: str, refined: bool = False) -> PreisachNNLS:
    """One NNLS fit of Fig. 4.8, timed, with its peak traced memory."""
    a, b = mesh_thresholds({"n": n, "lo": 0.001, "hi": 4.99})
    cls = RefinedPreisachNNLS if refined else PreisachNNLS
    tracemalloc.start()
    t0 = time.perf_counter()
    est = cls(a, b, path=path, step=20, solver=solver).fit(u, y)
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    what = f"refined x8 from n = {n}" if refined else f"n = {n}"
    print(
        f"NNLS {what} ({est.n_relays} relays, {est.n_columns_} columns), solver "
        f"{solver!r}: {dt:.1f} s, peak {peak / 2**20:,.0f} MiB, residual "
        f"{est.residual_rms_ * 1e6:.6f} um"
    )
    return est


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--direct-70", action="store_true", help="also the full-matrix BVLS at n = 70 (minutes)"
    )
    add_results_option(ap)
    args = ap.parse_args()
    with recorded(
        "bench_identification",
        "online identifiers, filtered regressors and the offline NNLS fit",
        args.write_results,
    ):
        run(args.direct_70)


def run(direct_70: bool) -> None:
    """Every part in turn, one line each."""
    online()
    u, y, path = fig4_8_record()
    regressors(u, path)
    PreisachNNLS(*mesh_thresholds({"n": 5}), path=path, step=20).fit(u[:4000], y[:4000])
    q = nnls(u, y, path, 35, "qr")
    d = nnls(u, y, path, 35, "direct")
    print(
        f"  n = 35, qr vs direct: max |weight difference| "
        f"{np.max(np.abs(q.weights_ - d.weights_)):.1e} (largest weight "
        f"{d.weights_.max():.1e}), offset {abs(q.offset_ - d.offset_):.1e}"
    )
    nnls(u, y, path, 70, "qr")
    if direct_70:
        nnls(u, y, path, 70, "direct")
    nnls(u, y, path, 35, "qr", refined=True)
    nnls(u, y, path, 35, "direct", refined=True)


def online() -> None:
    """Real-time factors of the two online identifiers at 630 relays."""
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
