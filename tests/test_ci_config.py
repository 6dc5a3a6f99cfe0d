"""The hosted CI gate and the local habits agree: .github/workflows/ci.yml has its jobs,
``make lint`` runs what the lint job runs, pre-commit runs the same ruff, and the
lowest-versions job pins the floors that pyproject.toml states."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
WORKFLOW = ROOT / ".github" / "workflows" / "ci.yml"
#: this venv's ruff, not whichever is first on PATH
RUFF = str(Path(sys.executable).with_name("ruff"))
LINT_COMMANDS = [
    "ruff check msmctl tests benchmarks",
    "ruff format --check msmctl tests benchmarks",
]


def _workflow() -> dict:
    return yaml.safe_load(WORKFLOW.read_text())


def _runs(job: dict) -> list[str]:
    """The shell lines of a job's ``run`` steps."""
    return [
        line.strip()
        for step in job["steps"]
        if "run" in step
        for line in step["run"].splitlines()
        if line.strip()
    ]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _constraint_file(job: dict) -> Path:
    value = job["env"]["PIP_CONSTRAINT"]
    return ROOT / value.replace("${{ github.workspace }}/", "")


def _pins(path: Path) -> dict[str, Version]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            req = Requirement(line)
            (spec,) = req.specifier
            assert spec.operator == "==", line
            pins[req.name] = Version(spec.version)
    return pins


def test_the_workflow_has_its_jobs():
    wf = _workflow()
    triggers = wf.get("on", wf.get(True))  # PyYAML reads a bare `on` as True
    assert {"push", "pull_request"} <= set(triggers)
    jobs = wf["jobs"]
    assert {"lint", "docs", "test", "lowest"} <= set(jobs)
    assert "make lint" in _runs(jobs["lint"])
    assert "make docs" in _runs(jobs["docs"])
    for name in ("test", "lowest"):
        assert "make test" in _runs(jobs[name]), name
        assert any("apt-get install" in r and "libssl-dev" in r for r in _runs(jobs[name]))


def test_make_test_runs_on_python_3_11_and_3_12():
    job = _workflow()["jobs"]["test"]
    assert [str(v) for v in job["strategy"]["matrix"]["python-version"]] == ["3.11", "3.12"]
    (setup,) = [s for s in job["steps"] if s.get("uses", "").startswith("actions/setup-python")]
    assert setup["with"]["python-version"] == "${{ matrix.python-version }}"


def test_the_lowest_job_pins_the_floors_of_pyproject():
    job = _workflow()["jobs"]["lowest"]
    pins = _pins(_constraint_file(job))
    floors = {}
    for dep in _pyproject()["project"]["dependencies"]:
        req = Requirement(dep)
        for spec in req.specifier:
            if spec.operator == ">=":
                floors[req.name] = Version(spec.version)
    assert set(pins) == {"numba", "numpy"}
    for name, pinned in pins.items():
        assert pinned == floors[name], f"{name}: pinned {pinned}, pyproject's floor {floors[name]}"
    # at the oldest Python the project supports
    (setup,) = [s for s in job["steps"] if s.get("uses", "").startswith("actions/setup-python")]
    floor = _pyproject()["project"]["requires-python"].removeprefix(">=")
    assert str(setup["with"]["python-version"]) == floor


def _ruff_version() -> str:
    out = subprocess.run([RUFF, "--version"], capture_output=True, text=True, check=True).stdout
    return out.split()[1]


def test_one_ruff_for_ci_pre_commit_and_this_venv():
    ci = _pins(_constraint_file(_workflow()["jobs"]["lint"]))
    config = yaml.safe_load((ROOT / ".pre-commit-config.yaml").read_text())
    (repo,) = [r for r in config["repos"] if r["repo"].endswith("astral-sh/ruff-pre-commit")]
    assert {h["id"] for h in repo["hooks"]} == {"ruff-check", "ruff-format"}
    assert repo["rev"] == f"v{ci['ruff']}"
    assert Version(_ruff_version()) == ci["ruff"], "the venv's ruff is not CI's"


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_make_lint_runs_what_the_lint_job_runs():
    # the lint job runs `make lint` (checked above); this is what make lint runs
    # under make test, the outer make's flags (its jobserver) are not this make -n's
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    out = subprocess.run(
        ["make", "-n", "-s", "lint"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    ruff = [
        re.sub(r"^\S*ruff ", "ruff ", line.strip())
        for line in out.splitlines()
        if re.match(r"^\S*ruff ", line.strip())
    ]
    assert ruff == LINT_COMMANDS


def test_the_complexity_ceiling_is_todays_worst_function():
    """ruff's C901 ceiling is tight: lowered by one, some function breaks it (so when the
    worst function is split, this fails until the ceiling follows it down)."""
    lint = _pyproject()["tool"]["ruff"]["lint"]
    assert "C90" in lint["select"]
    ceiling = lint["mccabe"]["max-complexity"]
    res = subprocess.run(
        [
            RUFF,
            "check",
            "--select",
            "C901",
            "--output-format",
            "concise",
            "--config",
            f"lint.mccabe.max-complexity={ceiling - 1}",
            "msmctl",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert f"({ceiling} > {ceiling - 1})" in res.stdout, (
        f"no function has complexity {ceiling}: lower max-complexity to today's worst"
    )
    assert "msmctl/backends/udp.py" in lint["per-file-ignores"]
