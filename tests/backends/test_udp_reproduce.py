"""`msmctl reproduce --backend udp` (`make hardware`): the section-5.4 hardware specs on a
local msmtarget the command starts itself (its sim I/O simulating each spec's plant), then
the report with their rows beside the thesis's."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from msmctl.cli.app import app
from msmctl.runner.reproduce import thesis_specs
from msmctl.store import read_run


def test_hardware_specs_of_section_5_4_exist_and_are_not_in_make_run():
    names = {p.stem for p in thesis_specs("udp")}
    assert names == {"fig5_10_k_tuning", "fig5_11_sines", "table5_4_energy"}
    assert all(p.parent.name == "hardware" for p in thesis_specs("udp"))


def test_reproduce_on_a_local_target_writes_hardware_runs_and_the_report(tmp_path):
    from msmctl.backends.msmtarget import missing_toolchain

    if missing_toolchain():
        pytest.skip(f"msmtarget cannot be built here: {missing_toolchain()}")
    out = tmp_path / "results"
    res = CliRunner().invoke(
        app,
        [
            "reproduce",
            "--backend",
            "udp",
            "--only",
            "table5_4*",
            "--out",
            str(out),
            "--set",
            "sim.duration=0.3",
            "--set",
            "window=[0.1,0.3]",
            "--set",
            "hardware.settle_s=0.05",
        ],
    )
    assert res.exit_code == 0, res.output
    files = sorted((out / "table5_4_energy_hw").glob("*-udp-*.h5"))
    assert len(files) == 10
    recs = [read_run(f, load_model=False) for f in files]
    assert {r.attrs["backend"] for r in recs} == {"udp"}
    assert all(r.status == "completed" for r in recs), [r.attrs["message"] for r in recs]
    # the simulated plant's true displacement is in the log: the error signal is x
    assert {r.metrics["error_signal"] for r in recs} == {"x"}
    assert {r.metrics["target_io"] for r in recs} == {"sim"}
    report = (out / "report.md").read_text()
    table = report[report.index("Table 5.4") :]
    assert "table5_4_energy_hw" in table  # the hardware rows in the thesis's table
