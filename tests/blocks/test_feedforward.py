"""Feedforward sub-steps keep the model's hysteresis state on the current actually applied.

With ``substeps > 1`` the integrator passes through intermediate values the plant never
receives; a model stepped through them would remember extrema the plant never saw. With
the feedforward's model equal to the plant's, the model's output must therefore follow the
plant's through reversals and steps, and the loop must equal the plain Python loop.
"""

from __future__ import annotations

import numpy as np
import pytest
from naive import naive_relays

from msmctl.blocks.feedforward import Feedforward
from msmctl.blocks.hysteresis import PiecewiseActuator, Preisach
from msmctl.blocks.loop import Controller, run_closed_loop
from msmctl.blocks.sensor import Sensor
from msmctl.build import hysteresis_only_plant

FS = 2000.0


def _reference(n: int = int(6 * FS)) -> np.ndarray:
    """Ramp 0 -> 0.22 mm over 2 s, hold, then a step down to 0.18 mm at 3 s (m)."""
    t = np.arange(n) / FS
    return np.where(t < 3.0, np.minimum(t / 2.0, 1.0) * 2.2e-4, 1.8e-4)


def _ff_loop(model, K: float, substeps: int, r: np.ndarray) -> dict[str, np.ndarray]:
    """Feedforward alone, with its own model, on a plant of the same hysteresis alone."""
    plant = hysteresis_only_plant(model, FS)
    ff = Feedforward(model, K, FS, substeps)
    ctl = Controller("feedforward", Sensor(FS, filter_hz=None), None, ff, FS)
    sig, done = run_closed_loop(plant, ctl, r, np.zeros(r.size), 0.0)
    assert done == r.size
    return sig


def _naive_ff(alpha, beta, w, scale, offset, K, substeps, r, lo=0.0, hi=5.0):
    """The feedforward written out in plain Python: sub-steps on a scratch copy of the
    relays, then the model steps once, to the current sent out."""
    h = 1.0 / (FS * substeps)

    def out(g):
        return offset + scale * float(np.dot(w, g))

    g = naive_relays(alpha, beta, [lo])[-1]
    z, y = lo, out(g)
    u = np.empty(r.size)
    for k, rk in enumerate(r):
        scratch, ys = g.copy(), y
        for _ in range(substeps):
            z = min(max(z + K * h * (rk - ys), lo), hi)
            scratch = naive_relays(alpha, beta, [z], scratch)[-1]
            ys = out(scratch)
        g = naive_relays(alpha, beta, [z], g)[-1]
        y = out(g)
        u[k] = z
    return u


@pytest.mark.parametrize("substeps", [1, 4])
def test_feedforward_equals_the_plain_python_loop(substeps):
    grid = Preisach.grid(5, 0.001, 4.99, density="random", seed=4)
    model = Preisach(
        grid.alpha, grid.beta, grid.weights, scale=2.2e-4, offset=2.2e-4, evaluator="relay"
    )
    r = _reference(int(2.0 * FS)) * 1.8  # 0..0.4 mm: crosses most relays
    r[int(1.2 * FS) :] = 1.0e-4  # a step down: a reversal inside the loop
    K = 4e6
    sig = _ff_loop(model, K, substeps, r)
    ref = _naive_ff(grid.alpha, grid.beta, np.asarray(grid.weights), 2.2e-4, 2.2e-4, K, substeps, r)
    np.testing.assert_allclose(sig["u_ff"], ref, rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "K"), [("staircase", 8e6), ("preisach", 1e6)])
def test_substeps_keep_the_model_on_the_applied_current(name, K):
    model = (
        PiecewiseActuator()
        if name == "staircase"
        else Preisach.grid(35, 0.001, 4.99, density="gaussian", scale=1.1e-4, offset=1.1e-4)
    )
    r = _reference()
    sig = _ff_loop(model, K, 4, r)
    # independent of the loop: the same model driven by the currents the plant received
    model.reset()
    h = model.apply(sig["u_ff"])
    np.testing.assert_allclose(sig["y_model"], h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sig["x"][1:], h[:-1], rtol=0, atol=1e-12)
    # the held error after the step down is what substeps 1 leaves (before the fix:
    # 24.8 um on the staircase, 5.6 um on the smooth model)
    tail = slice(-int(FS), None)
    err4 = np.mean(np.abs(r[tail] - sig["x"][tail]))
    err1 = np.mean(np.abs(r[tail] - _ff_loop(model, K, 1, r)["x"][tail]))
    assert err4 <= err1 + 1e-9
    assert err4 < 0.5e-6
