"""The report with runs of one experiment from two sources (issue 23): Table 5.3 simulated
by msmctl and the same sets "run elsewhere", their logs read back as recorded runs. The
table has a sim, a recorded and the thesis column, each equal to its run files; each
conclusion is marked per source; the recorded runs name their log and its sha256."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import scipy.io
import yaml
from helpers import read_csv

from msmctl.report.thesis import load_values
from msmctl.spec.compose import file_sha256
from msmctl.store import read_run

SPEC = "experiments/thesis/table5_3_tracking.yaml"
SHORT = ("--set", "sim.duration=2", "--set", "window=[1,2]")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """``results/sim``: Table 5.3 shortened; ``results/recorded``: each of its runs' log
    (t, r, u and the displacement as the position reading) written as a MAT-file and run
    as a copy of the run's config with ``measurement: {from: FILE}``."""
    from typer.testing import CliRunner

    from msmctl.cli.app import app

    runner = CliRunner()
    root = tmp_path_factory.mktemp("sources")
    res = runner.invoke(app, ["run", SPEC, *SHORT, "--out", str(root / "sim")])
    assert res.exit_code == 0, res.output
    logs = root / "logs"
    logs.mkdir()
    for i, path in enumerate(sorted((root / "sim").glob("*.h5"))):
        rec = read_run(path, load_model=False)
        s = rec.signals
        log = logs / f"rig{i}.mat"
        scipy.io.savemat(log, {"t": s["t"], "r": s["r"], "u": s["u"], "y": s["x"]})
        data = yaml.safe_load(rec.config_text)
        data["measurement"] = {"from": str(log)}
        spec = logs / f"rig{i}.yaml"
        spec.write_text(yaml.safe_dump(data, sort_keys=False))
        res = runner.invoke(app, ["run", str(spec), "--out", str(root / "recorded")])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["report", str(root)])
    assert res.exit_code == 0, res.output
    return root


@pytest.mark.slow
def test_table_has_a_column_per_source_equal_to_the_run_files(results):
    header, rows = read_csv(results / "tables" / "table5_3.csv")
    for name in (
        "msmctl sim [m^2]",
        "msmctl recorded [m^2]",
        "thesis read as [m^2]",
        "sim run file",
        "recorded run file",
    ):
        assert name in header, name
    sim, rec, thesis = (
        header.index(h)
        for h in ("msmctl sim [m^2]", "msmctl recorded [m^2]", "thesis read as [m^2]")
    )
    sfile, rfile = header.index("sim run file"), header.index("recorded run file")
    sims = {p.name: read_run(p, load_model=False) for p in (results / "sim").glob("*.h5")}
    recs = {p.name: read_run(p, load_model=False) for p in (results / "recorded").glob("*.h5")}
    assert len(sims) == len(recs) == 6
    assert {r.attrs["backend"] for r in recs.values()} == {"recorded"}
    spec = load_values()["tables"]["table5_3"]
    thesis_si = {
        (e["technique"], e["reference"]): e["value"] * spec["si_factor"] for e in spec["rows"]
    }
    measured = [row for row in rows if row[sfile]]
    assert len(measured) == 6  # one row per (technique, reference): sim and recorded side by side
    for row in measured:
        s = sims[row[sfile]]
        # the recorded cell: run file, then its log's name and short sha256
        m = re.fullmatch(r"(\S+\.h5) \(log (\S+), sha256 ([0-9a-f]{12})\)", row[rfile])
        assert m, row[rfile]
        r = recs[m[1]]
        assert m[2] == "rig" + m[2][3:] and r.metrics["measurement_sha256"].startswith(m[3])
        assert r.metrics["measurement_sha256"] == file_sha256(Path(r.metrics["measurement_file"]))
        assert float(row[sim]) == s.metrics["mse_m2"]  # the exact stored values (repr)
        assert float(row[rec]) == r.metrics["mse_m2"]
        assert float(row[rec]) == pytest.approx(float(row[sim]), rel=1e-12, abs=0)
        assert r.config["controller"]["mode"] == s.params["controller.mode"]
        tech = {
            "Feedback": "feedback",
            "Feedforward": "feedforward",
            "Feedback + Feedforward": "both",
        }[row[0]]
        assert tech == s.params["controller.mode"]
        assert float(row[thesis]) == pytest.approx(thesis_si[(tech, row[1])], rel=1e-12)


@pytest.mark.slow
def test_conclusions_are_marked_per_source_and_logs_named_in_full(results):
    report = (results / "report.md").read_text()
    section = report[report.index("**Table 5.3") : report.index("**Table 5.4")]
    ids = load_values()["tables"]["table5_3"]["conclusions"]
    marks = {}
    for line in section.splitlines():
        m = re.match(
            r"- \*\*(reproduced|NOT reproduced|not measured)\*\* -- thesis: (.*?)"
            r"(?: \(holds| \(does NOT).*msmctl, table5_3_tracking \((\w+) runs\):",
            line,
        )
        if m:
            marks[(m[2], m[3])] = m[1]
    for c in ids:
        assert marks[(c["text"], "sim")] == marks[(c["text"], "recorded")], c["id"]
    assert len(marks) == 2 * len(ids)
    for p in (results / "recorded").glob("*.h5"):
        sha = read_run(p, load_model=False).metrics["measurement_sha256"]
        assert f"- note: recorded run `{p.name}`: log `" in section
        assert f"sha256 `{sha}`" in section
