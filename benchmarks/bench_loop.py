"""Closed-loop throughput: msmctl's kernel against a plain numba loop of the same arithmetic.

Two loops, 50 s at 2 kHz with laser noise and the 10 Hz filter F:

* the thesis loop: mode ``both``, a fast-evaluated Preisach feedforward (630 relays; also
  20,100), the staircase actuator + normalised G + 2 ms delay;
* feedback only on the linear plant (G with its 2 ms delay).

For each, the same run three ways, interleaved (repeats alternate, so load on the shared
machine hits all three alike): ``run_closed_loop`` (the API, allocation included), the
compiled kernel alone, and a plain loop written out below with every state in a local
variable, its output arrays allocated inside the timing like the API's (the first writes
to fresh pages cost up to 4 ms a run, on whichever loop gets fresh memory). The three
must agree bit for bit (checked). Then whether a fresh process compiles any kernel variant
or loads it from numba's cache.

Run: ``.venv/bin/python benchmarks/bench_loop.py [--write-results]``. Not a test: figures
depend on the machine.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import time

import numba
import numpy as np

FS = 2000.0
DURATION = 50.0
REPEATS = 15
NAMES = ("u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")
#: msmctl's own numba options (no fastmath), not its cache
PLAIN_OPTS = {"nogil": True, "fastmath": False, "error_model": "numpy"}


# --- the plain reference loops: the same arithmetic, in the same order, written out -------
@numba.njit(**PLAIN_OPTS)
def plain_thesis(r, noise, gA, gB, gC, gx, dbuf, fA, fB, fC, fD, fx, kp, ki, Ts,
                 K, h, u_lo, u_hi, mpf, mpi, msf, msi, z, yff, ppf, ppi, yh,
                 o_u, o_uff, o_ufb, o_x, o_h, o_ymeas, o_y, o_ymodel):  # fmt: skip
    """Mode both: fast-Preisach feedforward (one sub-step), staircase plant, delay, G, F, PI."""
    g00, g01, g10, g11 = gA[0, 0], gA[0, 1], gA[1, 0], gA[1, 1]
    gb0, gb1, gc0, gc1 = gB[0], gB[1], gC[0], gC[1]
    f00, f01, f10, f11 = fA[0, 0], fA[0, 1], fA[1, 0], fA[1, 1]
    fb0, fb1, fc0, fc1, fd = fB[0], fB[1], fC[0], fC[1], fD
    x0, x1, s0, s1 = gx[0], gx[1], fx[0], fx[1]
    integ = 0.0
    nd = dbuf.shape[0]
    dp = 0
    na, nb = mpi[0], mpi[1]  # fast Preisach tables (layout in hysteresis/_kernels.py)
    nt = nb + 1
    off_a = 5 + (na + 1) * nt
    off_b = off_a + na
    scale, offset, ia, ib = mpf[0], mpf[1], mpf[3], mpf[4]
    top = msi[0]
    nr, nf = ppi[0], ppi[1]  # staircase knots
    for k in range(r.shape[0]):
        x = 0.0 * 0.0 + gc0 * x0 + gc1 * x1
        ym = x + noise[k]
        y = fd * ym + fc0 * s0 + fc1 * s1
        s0, s1 = f00 * s0 + f01 * s1 + fb0 * ym, f10 * s0 + f11 * s1 + fb1 * ym
        rk = r[k]
        z = z + K * h * (rk - yff)
        if z > u_hi:
            z = u_hi
        elif z < u_lo:
            z = u_lo
        # p = #alpha values <= z, s = #beta values < z
        if z < mpf[off_a]:
            p = 0
        elif z >= mpf[off_a + na - 1]:
            p = na
        elif ia > 0.0:
            p = min(max(int((z - mpf[off_a]) * ia) + 1, 1), na - 1)
            while p < na and mpf[off_a + p] <= z:
                p += 1
            while p > 0 and mpf[off_a + p - 1] > z:
                p -= 1
        else:
            lo, hi = 0, na
            while lo < hi:
                mid = (lo + hi) >> 1
                if mpf[off_a + mid] <= z:
                    lo = mid + 1
                else:
                    hi = mid
            p = lo
        if z <= mpf[off_b]:
            s = 0
        elif z > mpf[off_b + nb - 1]:
            s = nb
        elif ib > 0.0:
            s = min(max(int((z - mpf[off_b]) * ib) + 1, 1), nb - 1)
            while s < nb and mpf[off_b + s] < z:
                s += 1
            while s > 0 and mpf[off_b + s - 1] >= z:
                s -= 1
        else:
            lo, hi = 0, nb
            while lo < hi:
                mid = (lo + hi) >> 1
                if mpf[off_b + mid] < z:
                    lo = mid + 1
                else:
                    hi = mid
            s = lo
        c = p + s
        ctop = msi[1 + 3 * top]
        ys = msf[top]
        if c != ctop:
            if c > ctop:
                if (top & 1) == 0:
                    top -= 1
                while c >= msi[1 + 3 * (top - 1)]:
                    top -= 2
                row = 5 + p * nt
                ys = msf[top] + 2.0 * (mpf[row + s] - mpf[row + msi[1 + 3 * top + 2]])
            else:
                if (top & 1) == 1:
                    top -= 1
                while c <= msi[1 + 3 * (top - 1)]:
                    top -= 2
                row = 5 + msi[1 + 3 * top + 1] * nt
                ys = msf[top] - 2.0 * (mpf[row + msi[1 + 3 * top + 2]] - mpf[row + s])
            top += 1
            msi[1 + 3 * top] = c
            msi[2 + 3 * top] = p
            msi[3 + 3 * top] = s
            msf[top] = ys
        yff = offset + scale * ys
        e = rk - y
        u_fb = kp * e + integ
        u_tot = z + u_fb
        if not ((u_tot > u_hi and e > 0.0) or (u_tot < u_lo and e < 0.0)):
            integ = integ + ki * Ts * e
        u = z + u_fb
        if u > u_hi:
            u = u_hi
        elif u < u_lo:
            u = u_lo
        if not (math.isfinite(x) and abs(x) < 1e6 and math.isfinite(u)):
            return k
        # staircase: min(fall(u), max(rise(u), previous output))
        if u <= ppf[0]:
            rise = ppf[nr]
        elif u >= ppf[nr - 1]:
            rise = ppf[2 * nr - 1]
        else:
            j = 1
            while ppf[j] < u:
                j += 1
            y0 = ppf[nr + j - 1]
            rise = y0 + (ppf[nr + j] - y0) * (u - ppf[j - 1]) / (ppf[j] - ppf[j - 1])
        of = 2 * nr
        if u <= ppf[of]:
            fall = ppf[of + nf]
        elif u >= ppf[of + nf - 1]:
            fall = ppf[of + 2 * nf - 1]
        else:
            j = 1
            while ppf[of + j] < u:
                j += 1
            y0 = ppf[of + nf + j - 1]
            fall = y0 + (ppf[of + nf + j] - y0) * (u - ppf[of + j - 1]) / (
                ppf[of + j] - ppf[of + j - 1]
            )
        yh = min(fall, max(rise, yh))
        d = dbuf[dp]
        dbuf[dp] = yh
        dp += 1
        if dp == nd:
            dp = 0
        x0, x1 = g00 * x0 + g01 * x1 + gb0 * d, g10 * x0 + g11 * x1 + gb1 * d
        o_u[k] = u
        o_uff[k] = z
        o_ufb[k] = u_fb
        o_x[k] = x
        o_h[k] = yh
        o_ymeas[k] = ym
        o_y[k] = y
        o_ymodel[k] = yff
    return r.shape[0]


@numba.njit(**PLAIN_OPTS)
def plain_linear_feedback(
    r,
    noise,
    gA,
    gB,
    gC,
    gx,
    dbuf,
    fA,
    fB,
    fC,
    fD,
    fx,
    kp,
    ki,
    Ts,
    u_lo,
    u_hi,
    o_u,
    o_uff,
    o_ufb,
    o_x,
    o_h,
    o_ymeas,
    o_y,
    o_ymodel,
):
    """Feedback only on the linear plant: F, PI, limiter, delay, G."""
    g00, g01, g10, g11 = gA[0, 0], gA[0, 1], gA[1, 0], gA[1, 1]
    gb0, gb1, gc0, gc1 = gB[0], gB[1], gC[0], gC[1]
    f00, f01, f10, f11 = fA[0, 0], fA[0, 1], fA[1, 0], fA[1, 1]
    fb0, fb1, fc0, fc1, fd = fB[0], fB[1], fC[0], fC[1], fD
    x0, x1, s0, s1 = gx[0], gx[1], fx[0], fx[1]
    integ = 0.0
    nd = dbuf.shape[0]
    dp = 0
    for k in range(r.shape[0]):
        x = 0.0 * 0.0 + gc0 * x0 + gc1 * x1
        ym = x + noise[k]
        y = fd * ym + fc0 * s0 + fc1 * s1
        s0, s1 = f00 * s0 + f01 * s1 + fb0 * ym, f10 * s0 + f11 * s1 + fb1 * ym
        e = r[k] - y
        u_fb = kp * e + integ
        u_tot = 0.0 + u_fb
        if not ((u_tot > u_hi and e > 0.0) or (u_tot < u_lo and e < 0.0)):
            integ = integ + ki * Ts * e
        u = 0.0 + u_fb
        if u > u_hi:
            u = u_hi
        elif u < u_lo:
            u = u_lo
        if not (math.isfinite(x) and abs(x) < 1e6 and math.isfinite(u)):
            return k
        d = dbuf[dp]
        dbuf[dp] = u
        dp += 1
        if dp == nd:
            dp = 0
        x0, x1 = g00 * x0 + g01 * x1 + gb0 * d, g10 * x0 + g11 * x1 + gb1 * d
        o_u[k] = u
        o_uff[k] = 0.0
        o_ufb[k] = u_fb
        o_x[k] = x
        o_h[k] = u
        o_ymeas[k] = ym
        o_y[k] = y
        o_ymodel[k] = 0.0
    return r.shape[0]


# --- the blocks --------------------------------------------------------------------------
def blocks(model_n: int = 35):
    """The thesis loop's blocks, fresh: ``(plant, controller, sensor)``."""
    from msmctl.blocks.feedforward import Feedforward
    from msmctl.blocks.hysteresis import PiecewiseActuator, Preisach
    from msmctl.blocks.loop import Controller, Plant
    from msmctl.blocks.lti import actuator_tf
    from msmctl.blocks.pi import DiscretePI
    from msmctl.blocks.sensor import Sensor

    plant = Plant(PiecewiseActuator(), actuator_tf(normalised=True), 0.002, FS)
    model = Preisach.grid(n=model_n, density="random", seed=0, scale=1.1e-4, offset=1.1e-4)
    ff = Feedforward(model, 1e6, FS)
    sensor = Sensor(fs=FS, noise_std=8e-6, filter_hz=10.0)
    ctrl = Controller("both", sensor, DiscretePI(11279.0, 306138.0, FS), ff, FS)
    return plant, ctrl, sensor


def linear_blocks():
    """Feedback only on the linear plant: ``(plant, controller, sensor)``."""
    from msmctl.blocks.loop import Controller, Plant
    from msmctl.blocks.lti import actuator_tf
    from msmctl.blocks.pi import DiscretePI
    from msmctl.blocks.sensor import Sensor

    plant = Plant(None, actuator_tf(), 0.002, FS)
    sensor = Sensor(fs=FS, noise_std=8e-6, filter_hz=10.0)
    ctrl = Controller("feedback", sensor, DiscretePI(11279.0, 306138.0, FS), None, FS)
    return plant, ctrl, sensor


def reference(n: int) -> np.ndarray:
    t = np.arange(n) / FS
    return 1.1e-4 + 1.1e-4 * np.sin(2 * np.pi * 0.5 * t - np.pi / 2)


def plain_run(make, plain, r):
    """The plain loop on fresh blocks, output allocation included: ``(seconds, signals)``."""
    plant, ctrl, sensor = make()
    noise = sensor.noise(r.size, seed=1)
    t0 = time.perf_counter()
    # allocated inside the timing, as run_closed_loop does: first writes to fresh pages
    # (page faults, up to 4 ms for 8 x 800 kB) fall on whichever loop gets fresh memory
    out = {k: np.empty(r.size) for k in NAMES}
    f, g = ctrl.sensor.filter, plant.G
    common = (
        r,
        noise,
        g.A,
        g.B,
        g.C,
        plant.gx,
        plant.dbuf,
        f.A,
        f.B,
        f.C,
        f.D,
        ctrl.fx,
        ctrl.pi.kp,
        ctrl.pi.ki,
        1.0 / ctrl.fs,
    )
    if ctrl.ff is None:
        args = (*common, ctrl.u_lo, ctrl.u_hi)
    else:
        args = (
            *common,
            ctrl.ff.K,
            ctrl.ff.h,
            ctrl.u_lo,
            ctrl.u_hi,
            ctrl.mpf,
            ctrl.mpi,
            ctrl.msf,
            ctrl.msi,
            ctrl.ff_state[0],
            ctrl.ff_state[1],
            plant.hpf,
            plant.hpi,
            plant.hsf[0],
        )
    done = plain(*args, *(out[k] for k in NAMES))
    dt = time.perf_counter() - t0
    assert done == r.size
    return dt, out


def kernel_run(make, r):
    """``run_closed_loop`` on fresh blocks: ``(API seconds, kernel-call seconds, signals)``."""
    from msmctl.blocks import loop

    plant, ctrl, sensor = make()
    noise = sensor.noise(r.size, seed=1)
    inner = []
    simulate = loop.simulate

    def timed(*args):
        t0 = time.perf_counter()
        done = simulate(*args)
        inner.append(time.perf_counter() - t0)
        return done

    loop.simulate = timed  # run_closed_loop looks the kernel up at call time
    try:
        t0 = time.perf_counter()
        sig, done = loop.run_closed_loop(plant, ctrl, r, noise)
        dt = time.perf_counter() - t0
    finally:
        loop.simulate = simulate
    assert done == r.size
    return dt, inner[0], sig


def compare(label: str, make, plain) -> None:
    """Interleaved repeats of the API, the kernel alone and the plain loop; medians."""
    r = reference(int(DURATION * FS))
    api, ker, pln = [], [], []
    for i in range(REPEATS + 1):
        a, k, sig = kernel_run(make, r)
        p, out = plain_run(make, plain, r)
        if i == 0:  # compiles (or loads) both; check the bits once
            same = all(np.array_equal(sig[name], out[name]) for name in NAMES)
            continue
        api.append(a)
        ker.append(k)
        pln.append(p)
    print(f"{label}, {DURATION:g} s at {FS:g} Hz, {REPEATS} interleaved runs, median (min):")
    for name, v in (
        ("run_closed_loop (API)", api),
        ("kernel call alone", ker),
        ("plain loop + outputs", pln),
    ):
        med, low = statistics.median(v), min(v)
        print(
            f"  {name:22s} {med * 1e3:6.2f} ms ({low * 1e3:5.2f})  "
            f"{DURATION / med:8,.0f}x ({DURATION / low:7,.0f}x) real time  "
            f"{med / (DURATION * FS) * 1e9:5.1f} ns/sample"
        )
    ma, mk, mp = (statistics.median(v) for v in (api, ker, pln))
    print(
        f"  API / plain {ma / mp:.2f}x (min {min(api) / min(pln):.2f}x), kernel alone / "
        f"plain {mk / mp:.2f}x (min {min(ker) / min(pln):.2f}x); signals bit-identical to "
        f"the plain loop: {same}"
    )


CACHE_PROBE = """
from msmctl._numba import enable_cache
enable_cache()
from benchmarks.bench_loop import blocks, linear_blocks
import numpy as np
from msmctl.blocks import loop
for make in (blocks, linear_blocks):
    plant, ctrl, _ = make()
    loop.run_closed_loop(plant, ctrl, np.zeros(10), np.zeros(10))
print(sum(sum(k.stats.cache_misses.values()) for k in loop._KERNELS.values()),
      sum(sum(k.stats.cache_hits.values()) for k in loop._KERNELS.values()),
      len(loop._KERNELS))
"""


def main() -> None:
    compare(
        "thesis loop: mode both, 630-relay fast Preisach feedforward, staircase plant",
        blocks,
        plain_thesis,
    )
    compare("same with a 20,100-relay feedforward (n = 200)", lambda: blocks(200), plain_thesis)
    compare("feedback only, linear plant", linear_blocks, plain_linear_feedback)
    for attempt in ("first", "second"):
        out = subprocess.run(
            [sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, check=True
        ).stdout.split()
        print(
            f"{attempt} fresh process: {out[2]} kernel variants, compiled {out[0]}, "
            f"loaded from numba's cache {out[1]}"
        )


if __name__ == "__main__":
    import argparse

    from _results import add_results_option, recorded

    _ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_results_option(_ap)
    with recorded(
        "bench_loop", "the closed loop against a plain numba loop", _ap.parse_args().write_results
    ):
        main()
