"""Figs. 5.3 and 5.5 (issue 25, item 5): the K sweeps drawn as the thesis needs them.

Each spec runs shortened (a 4 s identification and 6 s of control for Table 5.1, 10 s for
Table 5.2); the report's task for the figure is drawn with :func:`_save` wrapped, so the
test reads the figure's axes, not its pixels: how many panels, which K each holds, and
the zoom's time range. The split is checked against the runs' own signals: the curves in
Fig. 5.3's rail-to-rail row do not track (their error is as large as the reference's own
swing), the others do; and Fig. 5.5's zoom shows what tells K = 1e6 from 3e6 (the lower
gain lags each stair of the staircase hysteresis).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

import msmctl
from msmctl.report import figures_thesis
from msmctl.report.figures import thesis_tasks
from msmctl.report.runs import collect_runs

SPECS = ROOT / "experiments" / "thesis"

#: spec -> the overrides that shorten it here (the reference: a 0.5 Hz sine, so the zoom on
#: its last two periods is the last 4 s)
SHORT = {
    "table5_1_adaptive": [
        "sim.duration=10.0",
        "identifier.duration=4.0",
        "control.window=[8.0,10.0]",
        "validation.duration=1.0",
    ],
    "table5_2_tuning": ["sim.duration=10.0", "window=[8.0,10.0]"],
}


@pytest.fixture(scope="module")
def drawn(tmp_path_factory) -> dict[str, object]:
    """Both specs run shortened, then Figs. 5.3 and 5.5 drawn from the report's tasks:
    figure stem -> the matplotlib figure."""
    root = tmp_path_factory.mktemp("fig5_3_5_5")
    for name, sets in SHORT.items():
        recs = msmctl.run_spec(SPECS / f"{name}.yaml", sets=sets, out=root / name)
        assert [r.status for r in recs] == ["completed"] * len(recs), name
    runs, problems = collect_runs(root)
    assert not problems
    fdir = root / "figures"
    fdir.mkdir()
    tasks = {t.path.stem: t for t in thesis_tasks(runs, fdir)}
    out: dict[str, object] = {}
    save = figures_thesis._save

    def keep(fig, path, dpi=100):
        out[Path(path).stem] = fig
        return save(fig, path, dpi=dpi)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(figures_thesis, "_save", keep)
        for stem in ("fig5_3", "fig5_5"):
            assert tasks[stem].func is figures_thesis.k_sweep_figure
            assert tasks[stem].func(*tasks[stem].args) == fdir / f"{stem}.png"
    assert (fdir / "fig5_3.png").stat().st_size > 0
    return {"runs": runs, **out}


def _k_labels(ax) -> list[str]:
    return [ln.get_label() for ln in ax.get_lines() if ln.get_label().startswith("K =")]


def _grid(fig) -> list[list]:
    """The figure's axes as rows of (whole run, zoom)."""
    axes = fig.get_axes()
    assert len(axes) % 2 == 0
    return [axes[i : i + 2] for i in range(0, len(axes), 2)]


def _run(runs, name: str, k: float, **params):
    (r,) = [
        r
        for r in runs
        if r.name == name
        and r.config.get("control", r.config).get("controller", {}).get("feedforward", {}).get("K")
        == pytest.approx(k)
        and all(r.params.get(p) == v for p, v in params.items())
    ]
    return r


@pytest.mark.slow
def test_fig5_3_puts_the_rail_to_rail_gains_in_their_own_row(drawn):
    rows = _grid(drawn["fig5_3"])
    # displacement, error and current of the gains that track, then the rail-to-rail row
    assert len(rows) == 4
    tracking = ["K = 1e+02 (thesis K)", "K = 1e+03 (thesis K)", "K = 1e+04 (thesis K)"]
    rail = ["K = 1e+05 (thesis K)", "K = 1e+07 (thesis K)"]
    for full, zoom in rows[:3]:
        assert sorted(_k_labels(full)) == tracking and sorted(_k_labels(zoom)) == tracking
    assert sorted(_k_labels(rows[3][0])) == rail and sorted(_k_labels(rows[3][1])) == rail
    # the zoom: the sine's last two periods, 6..10 s of a run whose control phase is 4..10 s
    for _full, zoom in rows:
        lo, hi = zoom.get_xlim()
        # two periods of the 0.5 Hz sine, ending at the run's last sample (10 s - 1/fs)
        assert hi - lo == pytest.approx(4.0) and hi == pytest.approx(10.0, abs=1e-3)
        for line in zoom.get_lines():
            x = np.asarray(line.get_xdata(), dtype=float)
            if x.size > 2:  # a curve, drawn from the zoom's own samples
                assert x.min() >= lo - 1e-9 and x.max() <= hi + 1e-9
    # what the split means, from the runs' signals over the MSE window: the rail-to-rail
    # gains do not track (error RMS above half the reference's own RMS swing); the others do
    for k_thesis, tracks in ((1e2, True), (1e3, True), (1e4, True), (1e5, False), (1e7, False)):
        r = _run(
            drawn["runs"], "table5_1_adaptive", k_thesis / 1.1e-4, **{"identifier.adaptive": False}
        )
        t, ref, x = (r.signals[f"ctrl_{n}"][0] for n in ("t", "r", "x"))
        w = (t >= 8.0) & (t <= 10.0)
        err = np.sqrt(np.mean((ref[w] - x[w]) ** 2))
        swing = np.std(ref[w])
        assert (err < 0.5 * swing) == tracks, (k_thesis, err, swing)


@pytest.mark.slow
def test_fig5_5_zooms_on_the_last_periods_where_1e6_lags_the_stairs(drawn):
    rows = _grid(drawn["fig5_5"])
    # no gain of Fig. 5.5 is rail to rail: displacement, error and current only
    assert len(rows) == 3
    ks = ["K = 1e+06", "K = 3e+06", "K = 1e+07"]
    for full, zoom in rows:
        assert _k_labels(full) == ks and _k_labels(zoom) == ks
        lo, hi = zoom.get_xlim()
        # two periods of the 0.5 Hz sine, ending at the run's last sample (10 s - 1/fs)
        assert hi - lo == pytest.approx(4.0) and hi == pytest.approx(10.0, abs=1e-3)
        assert full.get_xlim()[0] < 1.0  # the whole run beside it
    # the zoom's error curves are r - x of the runs themselves, in µm, within the zoom
    zoom_err = {ln.get_label(): ln for ln in rows[1][1].get_lines() if ln.get_label() in ks}
    peaks = {}
    for k_text, k in zip(ks, (1e6, 3e6, 1e7), strict=True):
        r = _run(drawn["runs"], "table5_2_tuning", k, **{"controller.mode": "feedforward"})
        t, ref, x = (r.signals[n][0] for n in ("t", "r", "x"))
        tx, ey = (np.asarray(a, dtype=float) for a in zoom_err[k_text].get_data())
        idx = np.searchsorted(t, tx)
        np.testing.assert_allclose(ey, (ref[idx] - x[idx]) * 1e6, rtol=0, atol=1e-9)
        assert tx.min() >= 6.0 - 1e-3
        w = t >= 6.0
        peaks[k] = float(np.max(np.abs(ref[w] - x[w])))
    # what the zoom separates: K = 1e6 lags each stair (its error peaks at the stairs'
    # jumps), 3e6 follows them closer, and 1e7 oscillates beyond both
    assert peaks[3e6] < 0.8 * peaks[1e6] < peaks[1e7]
