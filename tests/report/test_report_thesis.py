"""The report's thesis columns are the data file's numbers, each reproduced mark follows
from the numbers in the table, and runs of different configs are never one row."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from helpers import read_csv, write_yaml

from msmctl.report.runs import collect_runs
from msmctl.report.thesis import (
    NOT_MEASURED,
    NOT_REPRODUCED,
    REPRODUCED,
    evaluate,
    load_values,
    thesis_comparisons,
)
from msmctl.runner.execute import execute

VALUES = load_values()


def _spec(name: str, duration: float, grid: dict) -> dict:
    return {
        "schema_version": 1,
        "name": name,
        "kind": "tracking",
        "seed": 0,
        "sim": {"fs": 2000.0, "duration": duration},
        "window": [duration / 2, duration],
        "plant": {"include": "plant/thesis_actuator.yaml"},
        "sensor": {"include": "sensor/ideal.yaml"},
        "controller": {"include": "controller/thesis_pi.yaml"},
        "reference": {"include": "references/sine_0_22mm.yaml"},
        "grid": grid,
    }


SINES = [{"include": "references/sine_0_22mm.yaml"}, {"include": "references/sine_0_1mm.yaml"}]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Table 5.3 at two lengths (two configs of one experiment) and Table 5.4's sines."""
    root = tmp_path_factory.mktemp("thesis")
    specs = {
        "t53_short": _spec(
            "table5_3_tracking",
            1.0,
            {"controller.mode": ["feedback", "feedforward", "both"], "reference": SINES},
        ),
        "t53_long": _spec(
            "table5_3_tracking",
            1.5,
            {"controller.mode": ["feedback", "feedforward", "both"], "reference": SINES},
        ),
        "t54": _spec(
            "table5_4_energy", 1.0, {"controller.mode": ["feedback", "both"], "reference": SINES}
        ),
    }
    for name, data in specs.items():
        ex = execute(write_yaml(root / f"{name}.yaml", data), out=root / "runs" / name)
        assert all(r.status == "completed" for r in ex.runs), name
    return root / "runs"


@pytest.fixture(scope="module")
def reported(results):
    """The report over :func:`results`, written once (figures are the slow part)."""
    from msmctl.report import write_report

    write_report(results)
    return results


@pytest.mark.slow
def test_thesis_column_is_the_data_file(reported):
    results = reported
    for name in ("table5_3", "table5_4"):
        spec = VALUES["tables"][name]
        header, rows = read_csv(results / "tables" / f"{name}.csv")
        th = header.index(next(h for h in header if h.startswith("thesis [")))
        si = header.index(next(h for h in header if h.startswith("thesis read as")))
        ms = header.index(next(h for h in header if h.startswith("msmctl [")))
        ratio = header.index("msmctl / thesis [1]")
        assert spec["stated_units"] in header[th] and spec["si_units"] in header[ms]
        tech = {
            "Feedback": "feedback",
            "Feedforward": "feedforward",
            "Feedback + Feedforward": "both",
        }
        printed = {(e["technique"], e["reference"]): e["value"] for e in spec["rows"]}
        seen = set()
        for row in rows:
            key = (tech[row[0]], row[1])
            if key in printed:  # the exact number of the data file, and its reading
                assert float(row[th]) == printed[key]
                assert float(row[si]) == pytest.approx(printed[key] * spec["si_factor"], rel=1e-15)
                if row[ms] != "-":
                    assert float(row[ratio]) == pytest.approx(
                        float(row[ms]) / float(row[si]), rel=1e-12
                    )
                seen.add(key)
            else:
                assert row[th] == "-"
        assert seen == set(printed)  # every thesis row shown (steps: "(no run)")


@pytest.mark.slow
def test_configs_that_differ_are_separate_rows(reported):
    results = reported
    header, rows = read_csv(results / "tables" / "table5_3.csv")
    group = header.index("msmctl runs (experiment [config that differs])")
    dur = header.index("duration [s]")
    groups = {r[group] for r in rows}
    assert groups == {
        "table5_3_tracking [sim.duration=1.0, window=[0.5, 1.0]]",
        "table5_3_tracking [sim.duration=1.5, window=[0.75, 1.5]]",
    }
    # one row per (group, technique, reference): the 1 s and 1.5 s runs never share one
    keys = [(r[group], r[0], r[1]) for r in rows]
    assert len(keys) == len(set(keys)) == 12
    for r in rows:
        assert float(r[dur]) == (1.0 if "duration=1.0" in r[group] else 1.5)
    _, gen = read_csv(results / "tables" / "runs_table5_3_tracking.csv")
    assert len(gen) == 12 and {row[2] for row in gen} == {
        "sim.duration=1.0, window=[0.5, 1.0]",
        "sim.duration=1.5, window=[0.75, 1.5]",
    }


def _independent_mark(check, pts):
    """The marks recomputed with numpy from the (technique, reference) -> MSE table."""
    if check["type"] == "best_technique":
        (ref,) = [check["reference"]] if isinstance(check["reference"], str) else check["reference"]
        techs = [t for t, r in pts if r == ref]
        return techs[int(np.argmin([pts[(t, ref)] for t in techs]))] == check["expect"]
    if check["type"] == "compare":
        ref = check["reference"]
        return pts[(check["higher"], ref)] > check.get("margin", 1.0) * pts[(check["lower"], ref)]
    qs = [pts[(check["num"], r)] / pts[(check["den"], r)] for r in check["references"]]
    if check["type"] == "ratio_above":
        return all(q > check["threshold"] for q in qs)
    if check["type"] == "ratio_below":
        return all(q < check["threshold"] for q in qs)
    return all(abs(q - 1) <= check["tolerance"] for q in qs)


@pytest.mark.slow
def test_marks_follow_from_the_numbers(reported):
    results = reported
    report = (results / "report.md").read_text()
    runs, _ = collect_runs(results)
    comps, _figs = thesis_comparisons(runs)
    seen = 0
    for comp in comps:
        name = comp.table.name
        if name not in ("table5_3", "table5_4"):
            assert all(v.mark == NOT_MEASURED for v in comp.verdicts)  # no such runs
            continue
        spec = VALUES["tables"][name]
        header, rows = read_csv(results / "tables" / f"{name}.csv")
        group = header.index("msmctl runs (experiment [config that differs])")
        ms = header.index(next(h for h in header if h.startswith("msmctl [")))
        tech = {
            "Feedback": "feedback",
            "Feedforward": "feedforward",
            "Feedback + Feedforward": "both",
        }
        for v in comp.verdicts:
            check = next(c for c in spec["conclusions"] if c["id"] == v.id)["check"]
            # the thesis's own numbers satisfy each conclusion as read
            assert v.thesis_holds is True, v.id
            pts = {
                (tech[r[0]], r[1]): float(r[ms])
                for r in rows
                if r[group] == v.group and r[ms] != "-"
            }
            refs = check.get("reference", check.get("references"))
            refs = [refs] if isinstance(refs, str) else refs
            if not all(any(k[1] == ref for k in pts) for ref in refs):
                assert v.mark == NOT_MEASURED
                continue
            expect = REPRODUCED if _independent_mark(check, pts) else NOT_REPRODUCED
            assert v.mark == expect, (v.id, v.group, pts)
            line = re.escape(f"**{v.mark}** -- thesis: {v.text}")
            assert re.search(line, report), v.id
            seen += 1
    assert seen == 4 * 2 + 1  # Table 5.3 in two groups, Table 5.4's sine conclusion
    assert "## Differences from the thesis" in report


@pytest.mark.parametrize(
    ("check", "values", "holds"),
    [
        (
            {"type": "argmin", "expect": 1e3},
            {("ff", 1e2): 3.0, ("ff", 1e3): 1.0, ("ff", 1e4): 2.0},
            True,
        ),
        (
            {"type": "argmin", "expect": 1e3},
            {("ff", 1e2): 3.0, ("ff", 1e3): 1.0, ("ff", 1e4): 0.5},
            False,
        ),
        ({"type": "argmax", "expect": 1e2}, {("ff", 1e2): 3.0, ("ff", 1e3): 1.0}, True),
        (
            {"type": "within_factor_of_best", "keys": [1e5], "factor": 5.0},
            {("ff", 1e3): 1.0, ("ff", 1e5): 4.9},
            True,
        ),
        (
            {"type": "within_factor_of_best", "keys": [1e5], "factor": 5.0},
            {("ff", 1e3): 1.0, ("ff", 1e5): 5.1},
            False,
        ),
        (
            {
                "type": "ratio_within",
                "references": ["s"],
                "num": "both",
                "den": "feedback",
                "tolerance": 0.05,
            },
            {("both", "s"): 1.04, ("feedback", "s"): 1.0},
            True,
        ),
        (
            {
                "type": "ratio_below",
                "references": ["s"],
                "num": "both",
                "den": "feedback",
                "threshold": 0.9,
            },
            {("both", "s"): 0.95, ("feedback", "s"): 1.0},
            False,
        ),
        (
            {"type": "compare", "reference": "s", "lower": "feedback", "higher": "both"},
            {("both", "s"): 1.0, ("feedback", "s"): 2.0},
            False,
        ),
        ({"type": "argmin", "expect": 1e3}, {("ff", 1e3): math.nan}, None),
    ],
)
def test_checks(check, values, holds):
    assert evaluate(check, values)[0] is holds


def test_every_conclusion_holds_on_the_thesis_numbers_as_read():
    comps, _ = thesis_comparisons([])
    for comp in comps:
        for v in comp.verdicts:
            assert v.mark == NOT_MEASURED
            # a check that cannot read the thesis's rows (5.2's feedforward-alone conclusion
            # has no printed MSE) is None; every other one holds
            assert v.thesis_holds is not False, (comp.table.name, v.id)
    assert sum(v.thesis_holds is True for c in comps for v in c.verdicts) == 11


@pytest.mark.slow
def test_reproduce_reports_progress_on_stderr(tmp_path, capsys):
    from helpers import TINY_SPEC

    from msmctl.runner.reproduce import main

    spec = write_yaml(tmp_path / "tiny.yaml", {**TINY_SPEC, "grid": {"model.n": [4, 6]}})
    assert main([spec], results=tmp_path / "out", workers=1) == 0
    err = capsys.readouterr().err
    assert re.search(r"\[0/2 runs\] .*tiny\.yaml: 2 runs starting \(\d+ s elapsed\)", err)
    assert re.search(r"\[2/2 runs\] .*tiny\.yaml: done", err)
    assert "[2/2 runs] writing the report" in err and "report: 2 run files read" in err
