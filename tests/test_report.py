"""msmctl report: the thesis tables' numbers are the run files' metrics; figures exist;
damaged files and empty directories are named and the rest is still written."""

from __future__ import annotations

import csv
import math

import pytest
from conftest import TINY_SPEC, write_yaml

from msmctl.runner.execute import execute
from msmctl.store import read_run


def tracking(name: str, grid: dict) -> dict:
    return {"schema_version": 1, "name": name, "kind": "tracking", "seed": 0,
            "sim": {"fs": 2000.0, "duration": 1.0}, "window": [0.5, 1.0],
            "reference": {"include": "references/sine_0_1mm.yaml"}, "grid": grid}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    specs = {
        "table5_2_tuning": tracking("table5_2_tuning", {
            "controller.mode": ["feedforward", "both"],
            "controller.feedforward.K": [1e6, 3e6, 1e7]}),
        "table5_3_tracking": tracking("table5_3_tracking", {
            "controller.mode": ["feedback", "feedforward", "both"],
            "reference": [{"include": "references/sine_0_22mm.yaml"},
                          {"include": "references/sine_0_1mm.yaml"}]}),
        "tiny": {**TINY_SPEC, "grid": {"model.n": [4, 6]}},
    }
    for name, data in specs.items():
        spec = write_yaml(root / f"{name}.yaml", data)
        ex = execute(spec, out=root / "runs" / name)
        assert all(r.status == "completed" for r in ex.runs), name
    return root / "runs"


def read_csv(path):
    with path.open() as fh:
        return list(csv.reader(fh))


def test_thesis_tables_equal_the_run_files(results, cli):
    result = cli("report", results)
    assert result.exit_code == 0, result.output
    files = {p.name: read_run(p, load_model=False) for p in results.rglob("*.h5")}
    t52 = read_csv(results / "tables" / "table5_2.csv")
    assert t52[0] == ["Feedforward integral gain [A/(m s)]", "Mean Square Error [m^2]",
                      "run file"]
    both = {n: r for n, r in files.items() if r.attrs["name"] == "table5_2_tuning"
            and r.params["controller.mode"] == "both"}
    assert len(t52) - 1 == len(both) == 3
    ks = []
    for label, mse, name in t52[1:]:
        rec = both[name]
        assert float(mse) == rec.metrics["mse_m2"]  # the exact stored value (repr)
        assert label == f"K = {rec.params['controller.feedforward.K']:.0e}"
        ks.append(rec.params["controller.feedforward.K"])
    assert ks == sorted(ks)
    t53 = read_csv(results / "tables" / "table5_3.csv")
    assert t53[0][2] == "Mean Square Error [m^2]"
    assert len(t53) - 1 == 6
    techniques = {"feedback": "Feedback", "feedforward": "Feedforward",
                  "both": "Feedback + Feedforward"}
    for tech, ref, mse, name in t53[1:]:
        rec = files[name]
        assert float(mse) == rec.metrics["mse_m2"]
        assert tech == techniques[rec.params["controller.mode"]]
        peak_mm = float(rec.signals["r"].max()) * 1e3
        assert ref == f"Sinusoidal {peak_mm:.3g} mm"
    report = (results / "report.md").read_text()
    assert "Table 5.2" in report and "Table 5.3" in report
    assert "Table 5.1: no runs named table5_1*" in report
    assert "Mean Square Error [m^2]" in result.stdout  # thesis tables on stdout
    generic = read_csv(results / "tables" / "runs_tiny.csv")
    assert "model.n" in generic[0] and "y_pp [model units]" in generic[0]
    for row in generic[1:]:
        rec = files[row[0]]
        assert math.isclose(float(row[generic[0].index("y_pp [model units]")]),
                            rec.metrics["y_pp"],
                            rel_tol=0, abs_tol=0)
    figs = {p.name for p in (results / "figures").glob("*.png")}
    assert "loops_tiny.png" in figs and "mse_vs_k_table5_2_tuning.png" in figs
    assert "bode_loop_1.png" in figs and "bode_feedforward_sensitivity.png" in figs
    assert any(f.startswith("tracking_table5_3") for f in figs)
    assert any(f.startswith("density_tiny") for f in figs)


def test_tex_format_writes_tex_tables(results, cli):
    result = cli("report", results, "--format", "tex")
    assert result.exit_code == 0, result.output
    assert r"\begin{tabular}" in result.stdout
    assert (results / "tables" / "table5_3.tex").read_text().count(r"\\") >= 7


def test_damaged_file_is_named_and_the_rest_written(results, tmp_path, cli):
    import shutil

    root = tmp_path / "mixed"
    shutil.copytree(results / "tiny", root / "tiny")
    bad = root / "tiny" / "broken-0000abcd.h5"
    bad.write_bytes(b"\x89HDF\r\n not really")
    (root / "tiny" / ".half-1234abcd.h5.77.tmp").write_bytes(b"x")  # a temporary: skipped
    result = cli("report", root)
    assert result.exit_code == 0, result.output
    assert f"{bad}: damaged or not a run file" in result.output
    report = (root / "report.md").read_text()
    assert "broken-0000abcd.h5" in report and ".half" not in report
    assert len(read_csv(root / "tables" / "runs_tiny.csv")) == 3
    assert (root / "figures" / "loops_tiny.png").exists()


def test_empty_directory_and_missing_directory(tmp_path, cli):
    result = cli("report", tmp_path)
    assert result.exit_code == 0
    assert f"{tmp_path}: no run files (*.h5) found" in result.output
    assert "no run files" in (tmp_path / "report.md").read_text()
    missing = cli("report", tmp_path / "nope")
    assert missing.exit_code == 2 and "not a directory" in missing.output
    bad = cli("report", tmp_path, "--format", "pdf")
    assert bad.exit_code == 2 and "--format" in bad.output
