"""An identification whose current turns back only at the ends of its range (a triangle or
sine between two limits: the major loop alone) is warned about before it runs, on one line
naming the file and key; one with reversals inside the range is not. The counter
(:func:`msmctl.signals.inner_reversals`) against a sample-by-sample state machine
(tests/naive.py) and a closed-form count."""

from __future__ import annotations

import math

import numpy as np
from helpers import write_yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from naive import naive_inner_reversals

from msmctl.signals import inner_reversals, triangle

FS = 2000.0


def test_a_triangle_a_sine_and_a_clipped_triangle_have_no_inner_reversal():
    t = np.arange(20_000) / FS
    tri = triangle(t, 2.5, 0.5, 2.5, -math.pi / 2)
    assert inner_reversals(tri) == 0
    assert inner_reversals(np.clip(tri, 0.0, 4.5)) == 0  # the plateau is the range's end
    assert inner_reversals(2.5 + 2.5 * np.sin(2 * np.pi * t)) == 0
    # noise below the dead band makes no reversal
    noisy = tri + np.random.default_rng(0).normal(0.0, 0.005, tri.size)
    assert inner_reversals(noisy) == 0


def test_a_decaying_sine_counts_the_extrema_inside_the_margin():
    # 2.5 + A(t) sin(2 pi t), A falling linearly from 2.5 to 0.2 over 10 s: extrema at
    # t = 0.25 + k/2, value 2.5 +- A(t); they count where they lie inside the range by
    # 5 % of its span (the last one too: the signal comes back from it by more than the
    # 2 % dead band)
    t = np.arange(20_000) / FS
    amp = np.linspace(2.5, 0.2, t.size)
    u = 2.5 + amp * np.sin(2 * np.pi * t)
    lo, hi = u.min(), u.max()
    inner = (lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo))
    expected = 0
    for k in range(20):
        tk = 0.25 + 0.5 * k
        a = 2.5 - 2.3 * tk / (t[-1])
        value = 2.5 + a if k % 2 == 0 else 2.5 - a
        expected += inner[0] < value < inner[1]
    assert expected == 16
    assert inner_reversals(u) == expected


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=300),
    st.floats(0.0, 0.2),
    st.floats(1e-3, 0.1),
)
def test_inner_reversals_equals_the_sample_by_sample_count(steps, margin, dead_band):
    u = np.cumsum(steps)
    assert inner_reversals(u, margin, dead_band) == naive_inner_reversals(u, margin, dead_band)


SPEC = """\
name: warn
kind: identification
seed: 4
sim: {{fs: 2000.0, duration: 0.5}}
model: {{type: preisach, n: 5, density: random}}
plant: {{dynamics: null}}
sensor: {{filter_hz: null}}
identifier: {{method: nnls, mesh: {{n: 5}}}}
excitation:
  - {{type: triangle, amplitude: 2.5, offset: 2.5, frequency: 2.0,
     phase: -1.5707963267948966, units: A}}
{more}validation: {{duration: 0.5}}
"""
RANDOM = "  - {type: smoothed_random, low: 0.0, high: 5.0, hold: 0.05, cutoff_hz: 10.0, units: A}\n"


def test_a_major_loop_excitation_is_warned_about_and_still_runs(tmp_path, cli):
    spec = write_yaml(tmp_path / "tri.yaml", SPEC.format(more=""))
    res = cli("run", spec, "--out", tmp_path / "out")
    assert res.exit_code == 0, res.output
    warned = [line for line in res.stderr.splitlines() if "warning" in line]
    assert len(warned) == 1
    assert f"{spec}: excitation: the current turns back only at the ends" in warned[0]
    assert "(0..5 A)" in warned[0]


def test_an_excitation_with_inner_reversals_is_not_warned_about(tmp_path, cli):
    spec = write_yaml(tmp_path / "rich.yaml", SPEC.format(more=RANDOM))
    res = cli("run", spec, "--out", tmp_path / "out")
    assert res.exit_code == 0, res.output
    assert "warning" not in res.stderr
