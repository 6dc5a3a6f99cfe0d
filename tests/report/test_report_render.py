"""The report in seconds (issue 26): long signals thinned for drawing to each bucket's
first, last, lowest and highest sample; figures drawn in worker processes, the same bytes
as in one; a figure drawn again only when the runs it reads or the figure code changed
(the inputs' hash in the PNG); the tables from the stored metrics, no signal read."""

from __future__ import annotations

import os

import numpy as np
import pytest
from helpers import TINY_SPEC, write_yaml

from msmctl.report.canvas import INPUTS_KEY, _figure, png_text, thin
from msmctl.report.figures import figure_tasks
from msmctl.report.render import inputs_hash, render
from msmctl.report.runs import collect_runs
from msmctl.report.tables import experiment_tables
from msmctl.report.thesis import thesis_comparisons
from msmctl.runner.execute import execute

TRACKING = {
    "schema_version": 1,
    "name": "table5_3_tracking",
    "kind": "tracking",
    "seed": 0,
    "sim": {"fs": 2000.0, "duration": 4.0},
    "window": [2.0, 4.0],
    "reference": {"include": "references/sine_0_1mm.yaml"},
    "grid": {"controller.mode": ["both"]},
}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    for name, data in {"tiny": TINY_SPEC, "t53": TRACKING}.items():
        ex = execute(write_yaml(root / f"{name}.yaml", data), out=root / "runs" / name)
        assert all(r.status == "completed" for r in ex.runs)
    return root / "runs"


def test_thin_keeps_each_buckets_extremes_and_leaves_short_or_unordered_lines():
    fig = _figure((7.0, 4.0))
    rng = np.random.default_rng(0)
    t = np.arange(200_000) / 2000.0
    y = np.sin(t) + rng.normal(0.0, 0.1, t.size)
    xt, yt = thin(fig, t, y)
    assert 1000 < xt.size < 20_000 and np.all(np.diff(xt) > 0)
    assert (xt[0], xt[-1], yt.min(), yt.max()) == (t[0], t[-1], y.min(), y.max())
    assert np.array_equal(yt, y[np.searchsorted(t, xt)])  # samples kept, none made up
    size = -(-t.size // 1540)  # the buckets: 2 per pixel column of 7 in at 110 dpi
    last = -(-t.size // size) - 1
    for b in (0, 17, last):  # every bucket's extremes are among the kept samples
        block = slice(b * size, (b + 1) * size)
        assert {y[block].min(), y[block].max()} <= set(
            yt[(xt >= t[block][0]) & (xt <= t[block][-1])]
        )
    assert thin(fig, t[:5000], y[:5000])[0].size == 5000
    u = np.sin(t)  # a loop, y against u: not a time axis, kept whole
    assert thin(fig, u, y)[0].size == t.size


def test_tables_read_no_signal(results):
    runs, problems = collect_runs(results)
    assert not problems and len(runs) == 2
    thesis_comparisons(runs)
    experiment_tables(runs)
    assert all(not r.signals._data for r in runs)  # names and units only
    tracking = next(r for r in runs if r.kind == "tracking")
    assert "r" in tracking.signals and tracking.signals["r"][1] == "m"
    assert tracking.signals["r"][0].size == 8000


def _tasks(results, fdir):
    """The figures but the Bode plots' (the slow ones, and they read no signal)."""
    return [
        t
        for t in figure_tasks(collect_runs(results)[0], fdir)
        if not t.path.name.startswith("bode_loop")
    ]


def test_figures_are_drawn_again_only_when_their_runs_change(results, tmp_path):
    fdir = tmp_path / "figures"
    (fdir / "runs").mkdir(parents=True)
    first = render(_tasks(results, fdir), workers=2)
    stamp = {p: p.stat().st_mtime_ns for p in first.figures}
    assert all(png_text(p, INPUTS_KEY) for p in first.figures)
    again = render(_tasks(results, fdir), workers=2)
    assert again.drawn == 0 and again.kept == len(first.figures)
    assert all(p.stat().st_mtime_ns == stamp[p] for p in first.figures)
    # one run written again: the figures that read it are drawn, the others kept
    run = sorted((results / "t53").glob("*.h5"))[0]
    os.utime(run, ns=(run.stat().st_atime_ns, run.stat().st_mtime_ns + 10**9))
    third = render(_tasks(results, fdir), workers=2)
    redrawn = {p.name for p in third.figures if p.stat().st_mtime_ns != stamp[p]}
    assert f"tracking_table5_3_tracking_{run.stem}.png" in redrawn
    assert "loops_tiny.png" not in redrawn and "fig5_7b.png" in redrawn
    assert 0 < third.drawn < len(first.figures)


def test_parallel_figures_are_the_serial_bytes(results, tmp_path):
    out = {}
    for workers in (1, 2):
        fdir = tmp_path / f"w{workers}"
        (fdir / "runs").mkdir(parents=True)
        tasks = _tasks(results, fdir)
        rendered = render(tasks, workers=workers)
        assert rendered.drawn == len(rendered.figures) >= 4
        out[workers] = {p.relative_to(fdir): p.read_bytes() for p in rendered.figures}
        assert {png_text(t.path, INPUTS_KEY) for t in tasks if t.path.exists()} == {
            inputs_hash(t) for t in tasks if t.path.exists()
        }
    assert out[1] == out[2]
