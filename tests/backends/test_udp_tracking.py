"""`msmctl run --backend udp`: the same tracking spec on msmtarget, from the command line;
bad hardware arguments refused in one line before any run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import target_args, write_yaml
from typer.testing import CliRunner

from msmctl.backends.protocol import create_key
from msmctl.cli.app import app
from msmctl.store import read_run

SPEC = """\
name: udp-track
kind: tracking
sim: {fs: 2000, duration: 1.0}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/laser.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 2}
window: [0.5, 1.0]
"""


@pytest.fixture
def spec(tmp_path):
    return write_yaml(tmp_path / "track.yaml", SPEC)


def test_a_tracking_spec_runs_unchanged_on_the_target(spec, tmp_path, local_target):
    tp = local_target(spec)
    res = CliRunner().invoke(
        app, ["run", str(spec), *target_args(tp), "--out", str(tmp_path / "o"), "--json"]
    )
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    assert run["status"] == "completed" and "-udp-" in run["file"]
    rec = read_run(run["file"])
    assert rec.units["u"] == "A" and rec.units["y_meas"] == "m" and rec.units["x"] == "m"
    assert rec.units["tick_wake_latency"] == "s"
    t, r, x, u = (rec.signals[k] for k in ("t", "r", "x", "u"))
    assert t.size == 2000 and np.all((u >= 0.0) & (u <= 5.0))
    sel = (t >= 0.5 - 1e-12) & (t <= 1.0 + 1e-12)
    assert np.sqrt(np.mean((r[sel] - x[sel]) ** 2)) == pytest.approx(
        rec.metrics["rmse_m"], rel=1e-12
    )
    assert rec.metrics["error_signal"] == "x" and rec.metrics["target_io"] == "sim"
    assert rec.metrics["target_log_lossless"] == 1
    assert 0 < rec.metrics["target_wake_p50_s"] <= rec.metrics["target_wake_max_s"]


def test_no_target_gives_a_failed_run_not_a_traceback(spec, tmp_path):
    create_key(tmp_path / "k")
    # nothing listens on this loopback port: HELLO is never answered
    res = CliRunner().invoke(
        app,
        [
            "run",
            str(spec),
            "--backend",
            "udp",
            "--target",
            "127.0.0.1:9",
            "--start-timeout",
            "0.5",
            "--out",
            str(tmp_path),
            "--json",
            "--key-file",
            str(tmp_path / "k"),
        ],
    )
    assert res.exit_code == 1
    (run,) = json.loads(res.stdout)["runs"]
    assert run["status"] == "failed" and "no answer to HELLO" in run["message"]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--backend", "udp"], "--target"),
        (["--backend", "udp", "--target", "nowhere"], "HOST:PORT"),
        (
            ["--backend", "udp", "--target", "127.0.0.1:9", "--key-file", "/nonexistent/k"],
            "no key file",
        ),
        (["--backend", "udp", "--target", "127.0.0.1:9", "--link", "radio"], "--link"),
        (["--backend", "tcp"], "backend"),
        (["--set", "plant.current_limits=[0, 6]"], "rated range"),
    ],
)
def test_bad_hardware_arguments_and_unsafe_limits_are_refused(spec, tmp_path, args, needle):
    res = CliRunner().invoke(app, ["run", str(spec), "--out", str(tmp_path), *args])
    assert res.exit_code == 2, res.output
    assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.h5"))


def test_the_dedicated_link_profile_runs_the_same_record(spec, tmp_path, local_target):
    tp = local_target(spec)
    files = []
    for profile in ("authenticated", "dedicated-link"):
        res = CliRunner().invoke(
            app,
            [
                "run",
                str(spec),
                *target_args(tp),
                "--link",
                profile,
                "--out",
                str(tmp_path / profile),
                "--json",
            ],
        )
        assert res.exit_code == 0, res.output
        files.append(json.loads(res.stdout)["runs"][0]["file"])
    a, b = (read_run(f).signals for f in files)
    for name in ("u", "x", "y_meas", "y", "u_ff", "u_fb"):
        assert np.array_equal(a[name], b[name]), name
    assert "dedicated-link" in tp.stderr()
