"""msmctl report: the thesis tables' numbers are the run files' metrics; figures exist;
damaged files and empty directories are named and the rest is still written."""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import subprocess
import sys
import textwrap

import pytest
from helpers import TINY_SPEC, write_yaml

from msmctl.runner.execute import execute
from msmctl.store import read_run


def tracking(name: str, grid: dict) -> dict:
    return {
        "schema_version": 1,
        "name": name,
        "kind": "tracking",
        "seed": 0,
        "sim": {"fs": 2000.0, "duration": 1.0},
        "window": [0.5, 1.0],
        "reference": {"include": "references/sine_0_1mm.yaml"},
        "grid": grid,
    }


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    specs = {
        "table5_2_tuning": tracking(
            "table5_2_tuning",
            {
                "controller.mode": ["feedforward", "both"],
                "controller.feedforward.K": [1e6, 3e6, 1e7],
            },
        ),
        "table5_3_tracking": tracking(
            "table5_3_tracking",
            {
                "controller.mode": ["feedback", "feedforward", "both"],
                "reference": [
                    {"include": "references/sine_0_22mm.yaml"},
                    {"include": "references/sine_0_1mm.yaml"},
                ],
            },
        ),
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


@pytest.mark.slow
def test_thesis_tables_equal_the_run_files(results, cli):
    result = cli("report", results)
    assert result.exit_code == 0, result.output
    files = {p.name: read_run(p, load_model=False) for p in results.rglob("*.h5")}
    t52 = read_csv(results / "tables" / "table5_2.csv")
    head = t52[0]
    assert head[:3] == ["Technique", "K (thesis) [as printed]", "K (msmctl) [A/(m s)]"]
    assert "msmctl [m^2]" in head and "thesis [mm^2, as printed]" in head
    col, fcol = head.index("msmctl [m^2]"), head.index("run file")
    runs52 = {n: r for n, r in files.items() if r.attrs["name"] == "table5_2_tuning"}
    rows = [row for row in t52[1:] if row[fcol]]
    assert len(rows) == len(runs52) == 6
    ks = []
    for row in rows:
        rec = runs52[row[fcol]]
        assert float(row[col]) == rec.metrics["mse_m2"]  # the exact stored value (repr)
        assert float(row[2]) == rec.params["controller.feedforward.K"]
        assert (
            row[0]
            == {"feedforward": "Feedforward", "both": "Feedback + Feedforward"}[
                rec.params["controller.mode"]
            ]
        )
        if row[0] != "Feedforward":
            ks.append(rec.params["controller.feedforward.K"])
    assert ks == sorted(ks)  # in the thesis's order: 1e6, 3e6, 1e7
    t53 = read_csv(results / "tables" / "table5_3.csv")
    col, fcol = t53[0].index("msmctl [m^2]"), t53[0].index("run file")
    rows = [row for row in t53[1:] if row[fcol]]
    assert len(rows) == 6
    techniques = {
        "feedback": "Feedback",
        "feedforward": "Feedforward",
        "both": "Feedback + Feedforward",
    }
    for row in rows:
        tech, ref, mse, name = row[0], row[1], row[col], row[fcol]
        rec = files[name]
        assert float(mse) == rec.metrics["mse_m2"]
        assert tech == techniques[rec.params["controller.mode"]]
        peak_mm = float(rec.signals["r"].max()) * 1e3
        assert ref == f"Sinusoidal {peak_mm:.3g} mm"
    report = (results / "report.md").read_text()
    assert "Table 5.2" in report and "Table 5.3" in report
    assert "Table 5.1" in report and "no runs named table5_1" in report
    assert "msmctl [m^2]" in result.stdout  # thesis tables on stdout
    # progress on stderr: runs read, tables, figures, each with the elapsed time
    assert re.search(r"msmctl report: \d+ run files read; tables \(\d+ s elapsed\)", result.stderr)
    assert re.search(r"msmctl report: \d+ figures written", result.stderr)
    generic = read_csv(results / "tables" / "runs_tiny.csv")
    assert "model.n" in generic[0] and "y_pp [model units]" in generic[0]
    for row in generic[1:]:
        rec = files[row[0]]
        assert math.isclose(
            float(row[generic[0].index("y_pp [model units]")]),
            rec.metrics["y_pp"],
            rel_tol=0,
            abs_tol=0,
        )
    figs = {p.name for p in (results / "figures").glob("*.png")}
    assert "loops_tiny.png" in figs and "mse_vs_k_table5_2_tuning.png" in figs
    assert "bode_loop_1.png" in figs and "bode_feedforward_sensitivity.png" in figs
    # one figure per thesis figure, named after it; per-run figures in a subfolder
    assert {"fig5_5.png", "fig5_6.png", "fig5_7a.png", "fig5_7b.png"} <= figs
    assert not any(f.startswith("tracking_") for f in figs)
    runs_figs = {p.name for p in (results / "figures" / "runs").glob("*.png")}
    assert any(f.startswith("tracking_table5_3") for f in runs_figs)
    assert any(f.startswith("density_tiny") for f in figs)


@pytest.mark.slow
def test_tex_format_writes_tex_tables(results, cli):
    result = cli("report", results, "--format", "tex")
    assert result.exit_code == 0, result.output
    assert r"\begin{tabular}" in result.stdout
    assert (results / "tables" / "table5_3.tex").read_text().count(r"\\") >= 7


@pytest.mark.slow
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


#: a small identification run: loops, differential error and true vs identified density
IDENT = {
    "schema_version": 1,
    "name": "tiny_ident",
    "kind": "identification",
    "seed": 2,
    "sim": {"fs": 2000.0, "duration": 0.5},
    "model": {"type": "preisach", "n": 5, "density": "random"},
    "plant": {"dynamics": None},
    "sensor": {"noise_std": 0.0, "filter_hz": None},
    "identifier": {"method": "recursive", "mesh": {"n": 5}},
    "excitation": [
        {
            "type": "sine",
            "amplitude": 2.5,
            "offset": 2.5,
            "frequency": 4.0,
            "phase": -1.5707963267948966,
        }
    ],
    "validation": {"duration": 0.25},
}

#: run in a fresh interpreter: the caller's backend is "svg" and pyplot is not loaded
#: (``matplotlib.get_backend()`` before ``use`` would itself import pyplot to resolve the
#: automatic backend, so the script only reads it after ``use``)
REPORT_SCRIPT = textwrap.dedent("""
    import json, sys
    import matplotlib
    matplotlib.use("svg")
    before = (matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules)
    from msmctl.report import write_report
    rep = write_report(sys.argv[1])
    # python-control (the Bode plots' frequency responses) imports pyplot; the report must
    # still leave pyplot's global figure state alone
    plt = sys.modules.get("matplotlib.pyplot")
    pyplot_figures = plt.get_fignums() if plt is not None else []
    print(json.dumps({"before": before, "pyplot_figures": pyplot_figures,
                      "backend": matplotlib.get_backend(),
                      "figures": [str(p) for p in rep.figures], "problems": rep.problems}))
""")


@pytest.mark.slow
def test_report_keeps_the_callers_backend_and_makes_no_pyplot_figure(results, tmp_path):
    root = tmp_path / "runs"
    for h5 in results.rglob("*.h5"):  # a copy: the module's results stay as they are
        dest = root / h5.relative_to(results)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(h5, dest)
    ex = execute(write_yaml(tmp_path / "ident.yaml", IDENT), out=root / "tiny_ident")
    assert all(r.status == "completed" for r in ex.runs)
    proc = subprocess.run(
        [sys.executable, "-c", REPORT_SCRIPT, str(root)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["before"] == ["svg", False]
    assert out["backend"] == "svg"  # not switched to Agg
    assert out["pyplot_figures"] == []  # pyplot's global figure state never touched
    assert out["problems"] == []
    names = {p.split("/")[-1] for p in out["figures"]}
    for prefix in (
        "loops_tiny",
        "tracking_table5_3",
        "mse_vs_k_table5_2",
        "bode_loop_1",
        "density_tiny",
        "ident_loops_tiny_ident",
        "ident_diff_error_tiny_ident",
        "ident_density_tiny_ident",
    ):
        assert any(n.startswith(prefix) for n in names), prefix
    fdir = root / "figures"
    written = sorted(p.relative_to(fdir).as_posix() for p in fdir.rglob("*") if p.is_file())
    assert written == sorted(p.split("/figures/")[-1] for p in out["figures"])  # no temporaries
    for name in written:
        assert (fdir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
