"""The thesis figures that had no spec (issue 13): Figs. 2.11-2.12, 3.2, 3.10-3.12 and 5.4.

Each spec runs shortened (``--set`` overrides) and the physical claim its figure makes is
checked from the stored signals against an independent reference: the loop area of a
Preisach model is sum 2 mu_i (alpha_i - beta_i) over its relays; the plain-Python models of
``naive.py`` give the outputs; the analytic sine is the reference; the steps of the mesh's
staircase (from the stored density) bound what the inversion leaves. Where msmctl does not
reproduce the thesis (Fig. 3.2's transfer response) or only barely (Fig. 5.4's harmful PI)
the test asserts what msmctl does, as the spec headers and docs/thesis.md say. Last, the report
writes the thesis-named figures and marks Fig. 5.4's conclusion from the numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from naive import naive_kp, naive_piecewise, naive_preisach

import msmctl
from msmctl.report.figures_thesis import loop_area, model_text
from msmctl.report.runs import Run
from msmctl.report.thesis import transfer_periods

SPECS = ROOT / "experiments" / "thesis"

#: spec -> the overrides that shorten it here
SHORT = {
    "fig2_11_density": ["sim.duration=2.0"],
    "fig3_2_pulses": ["sim.duration=4.0"],
    "fig3_10_inversion": ["sim.duration=4.0", "window=[2.0,4.0]"],
    # full size: 50 s take about 1 s once compiled, and a shorter identification turns
    # the PI's small effect around (15 s + 5 s: -2 % in MSE)
    "fig5_4_adaptive_pi": ["validation.duration=2.0"],
}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """One output folder per spec under a common root (the report reads it all)."""
    return tmp_path_factory.mktemp("thesis_extra")


@pytest.fixture(scope="module")
def records(root) -> dict[str, list]:
    """Each new spec, shortened, run once: name -> its run records in grid order."""
    out = {}
    for name, sets in SHORT.items():
        recs = msmctl.run_spec(SPECS / f"{name}.yaml", sets=sets, out=root / name)
        assert [r.status for r in recs] == ["completed"] * len(recs), name
        out[name] = recs
    return out


def _by(recs, key: str) -> dict[str, object]:
    return {
        str(r.params[key]) if not isinstance(r.params[key], dict) else model_text(r.params[key]): r
        for r in recs
    }


# --------------------------------------------------------------------------- Figs. 2.11-2.12
@pytest.mark.slow
def test_fig2_12_density_changes_the_loop(records):
    recs = _by(records["fig2_11_density"], "model.density")
    assert set(recs) == {"random", "gaussian"}
    areas, spans = {}, {}
    for name, rec in recs.items():
        data, attrs = rec.model_arrays
        alpha, beta, w = (np.asarray(data[k]) for k in ("alpha", "beta", "weights"))
        assert w.sum() == pytest.approx(1.0)  # a normalised density (Fig. 2.11)
        u, y = rec.signals["u"], rec.signals["y"]
        # the output is the plain relay sum on the stored density: every 10th sample (the
        # sine's extrema fall on that grid, so no reversal is skipped)
        step = 10
        ref = naive_preisach(
            alpha, beta, w, u[::step], scale=attrs["scale"], offset=attrs["offset"]
        )
        np.testing.assert_allclose(y[::step], ref, atol=1e-12)
        # one period of the 1 Hz sine from 1 s: the major loop, whose area is exactly
        # sum 2 mu_i (alpha_i - beta_i) (each relay a rectangle 2 mu_i high, alpha - beta wide)
        one = slice(2000, 4001)
        areas[name] = loop_area(u[one], y[one])
        assert areas[name] == pytest.approx(float(np.sum(2 * w * (alpha - beta))), rel=0.01)
        # the rising branch (non-decreasing): the input span over which the output goes
        # from 25 % to 75 % of its swing
        yr, ur = y[2000:3001], u[2000:3001]
        i25, i75 = np.searchsorted(yr, yr[0] + np.array([0.25, 0.75]) * np.ptp(yr))
        spans[name] = float(ur[i75] - ur[i25])
    # the density shapes the loop: the gaussian one is narrower (area 2.89 against 3.39
    # A) and steeper (half its swing within 1.2 A of input, against 1.9 A)
    assert areas["gaussian"] < 0.9 * areas["random"]
    assert spans["gaussian"] < 0.7 * spans["random"]


# --------------------------------------------------------------------------- Fig. 3.2
@pytest.mark.slow
def test_fig3_2_models_accommodate_at_the_first_pulse(records):
    recs = _by(records["fig3_2_pulses"], "model")
    assert set(recs) == {"staircase (App. B.2)", "KP, 3 operators"}
    for name, rec in recs.items():
        u, y = rec.signals["u"], rec.signals["y"]
        m = rec.config["model"]
        if m["type"] == "piecewise":
            from msmctl.blocks.hysteresis.piecewise import staircase_knots

            ru, ry = staircase_knots(m["rise_thresholds"], m["rise_levels"], "rise")
            fu, fy = staircase_knots(m["fall_thresholds"], m["fall_levels"], "fall")
            ref = naive_piecewise(ru, ry, fu, fy, u)
        else:
            ref = naive_kp(m["alpha"], m["beta"], m["weights"], m["widths"], u, offset=m["offset"])
        np.testing.assert_allclose(y, ref, atol=1e-15)
        # 5 A pulses, 1 s period: every period repeats the first one exactly, so the
        # "transfer" response the thesis's actuator shows (two transitions before the
        # accommodated level) does not occur: the model is accommodated from its first pulse
        periods = y[: 4 * 2000].reshape(4, 2000)
        assert np.array_equal(periods, np.broadcast_to(periods[0], periods.shape)), name
        # and its two levels are the model's saturations: the full stroke, 0.22 mm, and 0 m
        assert y[500] == pytest.approx(2.2e-4, rel=0.02) and y[1500] == pytest.approx(
            y.min(), abs=1e-9
        )


# --------------------------------------------------------------------------- Figs. 3.10-3.12
def _window(rec):
    t = rec.signals["t"]
    t0, t1 = rec.config["window"]
    return (t >= t0) & (t <= t1)


@pytest.mark.slow
def test_fig3_10_feedforward_inverts_the_smooth_model(records, tmp_path):
    recs = _by(records["fig3_10_inversion"], "plant.hysteresis")
    smooth, stairs = recs["Preisach 35x35, random density"], recs["staircase (App. B.2)"]
    sel = _window(smooth)
    t, r = smooth.signals["t"], smooth.signals["r"]
    # the reference is the analytic sine 0..0.22 mm at 0.5 Hz (independent of msmctl)
    np.testing.assert_allclose(r, 1.1e-4 * (1 - np.cos(np.pi * t)), atol=1e-12)
    # K = 1e7 on the metre-scale Preisach model: the loop gain K h s stays below the
    # discrete limit 2, and the plant's hysteresis output follows the reference: the
    # feedforward current is H's inverse (Fig. 3.10b); x against r is the unit-slope
    # line of Fig. 3.11b
    assert smooth.metrics["ff_beyond_stability_limit"] == 0
    h = smooth.signals["h"]
    err = np.abs(r[sel] - h[sel])
    assert np.sqrt(np.mean(err**2)) < 0.02 * np.ptp(r)
    slope = np.polyfit(r[sel], smooth.signals["x"][sel], 1)[0]
    assert slope == pytest.approx(1.0, abs=0.02)
    # what is left is the mesh's staircase: a row of relays (one alpha) switches at once,
    # a step of sum 2 mu_i scale over the row (the stored density); the inversion holds r
    # within one step (RMS within half the median step), whatever K
    data, attrs = smooth.model_arrays
    alpha, w = np.asarray(data["alpha"]), np.asarray(data["weights"])
    steps = np.array([2 * attrs["scale"] * w[alpha == a].sum() for a in np.unique(alpha)])
    assert err.max() < steps.max()
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.median(steps)
    # eq. 3.7: e = jw / (jw + K A) r; ten times smaller K, a larger error (not ten times:
    # after each reversal the slope A is 0 and the staircase's floor stays)
    (slow,) = msmctl.run_spec(
        SPECS / "fig3_10_inversion.yaml",
        out=tmp_path,
        sets=[
            *SHORT["fig3_10_inversion"],
            "controller.feedforward.K=1e6",
            "plant.hysteresis={type: preisach, n: 35, lo: 0.001, hi: 4.99, density: random, "
            "scale: 1.1e-4, offset: 1.1e-4}",
        ],
    )
    e7 = np.sqrt(np.mean((r[sel] - smooth.signals["y_model"][sel]) ** 2))
    e6 = np.sqrt(np.mean((slow.signals["r"][sel] - slow.signals["y_model"][sel]) ** 2))
    assert e6 > 2 * e7
    # the actuator's staircase at the same K: K h s beyond 2 (flagged), a larger error
    assert stairs.metrics["ff_beyond_stability_limit"] == 1
    assert stairs.metrics["rmse_m"] > 3 * smooth.metrics["rmse_m"]


# --------------------------------------------------------------------------- Fig. 5.4
@pytest.mark.slow
def test_fig5_4_pi_in_the_adaptive_loop(records):
    recs = _by(records["fig5_4_adaptive_pi"], "control.controller.mode")
    ff, both = recs["feedforward"], recs["both"]
    for rec in (ff, both):
        s = rec.signals
        t0, t1 = rec.config["control"]["window"]
        sel = (s["ctrl_t"] >= t0 - 1e-12) & (s["ctrl_t"] <= t1 + 1e-12)
        mse = float(np.mean((s["ctrl_r"][sel] - s["ctrl_x"][sel]) ** 2))
        assert rec.metrics["mse_m2"] == pytest.approx(mse, rel=1e-12)
        assert rec.metrics["adaptive"] == 1
    # what msmctl measures (fig5_4_adaptive_pi.yaml): the PI makes the adaptive loop
    # slightly worse, in the thesis's window (+5.5 % in MSE) and in every 2 s window of
    # the control phase after its first period, never by as much as 20 %; its current
    # stays small beside the feedforward's
    ratio = both.metrics["mse_m2"] / ff.metrics["mse_m2"]
    assert 1.0 < ratio < 1.2
    s_ff, s_both = ff.signals, both.signals
    t = s_ff["ctrl_t"]
    np.testing.assert_array_equal(t, s_both["ctrl_t"])
    for t0 in np.arange(32.0, 50.0, 2.0):
        m = (t >= t0) & (t <= t0 + 2.0)
        mse = [np.mean((s["ctrl_r"][m] - s["ctrl_x"][m]) ** 2) for s in (s_ff, s_both)]
        assert 1.0 < mse[1] / mse[0] < 1.2, t0
    u_pi = s_both["ctrl_u"] - s_both["ctrl_u_ff"]
    assert np.std(u_pi) < 0.05 * np.std(s_both["ctrl_u_ff"])


# --------------------------------------------------------------------------- the report
@pytest.mark.slow
def test_report_writes_the_thesis_named_figures(records, root):
    from msmctl.report import write_report

    rep = write_report(root)
    names = {p.name for p in rep.figures}
    for stem in ("fig2_11", "fig2_12", "fig3_2", "fig3_10", "fig3_11", "fig3_12", "fig5_4"):
        path = root / "figures" / f"{stem}.png"
        assert f"{stem}.png" in names and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", stem
    text = rep.report.read_text()
    ff = _by(records["fig5_4_adaptive_pi"], "control.controller.mode")
    worse = ff["both"].metrics["mse_m2"] > 1.05 * ff["feedforward"].metrics["mse_m2"]
    mark = "reproduced" if worse else "NOT reproduced"
    assert f"**{mark}** -- thesis: the PI regulator has a negative effect" in text
    heading = "**Conclusions the thesis draws from its figures (Fig. 3.2, Fig. 5.4, Fig. 5.8, "
    assert heading + "Fig. 5.9)**" in text
    # Fig. 3.2's transfer response: not reproduced, and listed with what the runs measured
    assert "**NOT reproduced** -- thesis: the response crosses a transfer response" in text
    differences = text.split("## Differences from the thesis")[1].split("## Experiments")[0]
    assert "- fig3_2: thesis:" in differences
    assert "model=piecewise: output 0 to 220 um; periodic after 0 input periods" in differences


def _pulse_run(y: np.ndarray, period: float = 0.01, fs: float = 1000.0) -> Run:
    config = {"sim": {"fs": fs}, "input": {"type": "pulse_train", "period": period}}
    return Run(
        path=Path("x.h5"),
        name="p",
        kind="hysteresis",
        status="completed",
        params={},
        metrics={},
        config=config,
        signals={"y": (y, "m")},
        model_class=None,
        model_arrays=None,
    )


def test_transfer_periods_counts_the_periods_before_the_response_repeats():
    one = np.r_[np.ones(5), np.zeros(5)]
    assert transfer_periods(_pulse_run(np.tile(one, 6))) == 0
    # two transfer periods (lower levels, as the thesis's actuator shows), then accommodated
    y = np.concatenate([0.5 * one, 0.8 * one, np.tile(one, 4)])
    assert transfer_periods(_pulse_run(y)) == 2
    # never repeats: all but the last period
    assert transfer_periods(_pulse_run(np.concatenate([k * one for k in range(1, 6)]))) == 4
    assert transfer_periods(_pulse_run(np.tile(one, 2))) is None  # too short to tell
    assert transfer_periods(_pulse_run(np.tile(one, 6), period=0.0105)) is None  # not whole
