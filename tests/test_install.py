"""msmctl installs anywhere: the wheel carries the shipped YAML, shipped specs are found from
any working directory, and Dask is an extra whose absence is one line of bad input.

The slow test builds the wheel from the checkout, installs it into a fresh venv (its
dependencies borrowed from the test's own environment, nothing downloaded) and runs the
installed ``msmctl`` outside the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest
from helpers import ROOT, TINY_SPEC, write_yaml

from msmctl import resources

CHECKOUT = ROOT
TRACKING = "experiments/thesis/table5_3_tracking.yaml"
HYSTERESIS = "experiments/thesis/fig2_9_hysteresis.yaml"
#: what a wheel build reads from the checkout (setup.py copies configs/, experiments/ and
#: target/'s sources)
BUILD_INPUTS = (
    "pyproject.toml",
    "setup.py",
    "MANIFEST.in",
    "README.md",
    "msmctl",
    "configs",
    "experiments",
    "target",
)
NO_DASK = "msmctl: error: --scheduler needs Dask: pip install 'msmctl[dask]'"


# --------------------------------------------------------------------------- spec paths
def test_shipped_spec_is_found_from_another_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = resources.experiments_dir() / "thesis" / "table5_3_tracking.yaml"
    assert shipped.is_file()
    assert resources.resolve_spec_path(TRACKING) == shipped
    assert resources.resolve_spec_path("thesis/table5_3_tracking.yaml") == shipped


def test_existing_or_unknown_paths_are_left_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    local = tmp_path / "experiments" / "thesis" / "table5_3_tracking.yaml"
    local.parent.mkdir(parents=True)
    local.write_text("name: mine\n")
    # a file that exists wins over the shipped one of the same name
    assert resources.resolve_spec_path(TRACKING) == Path(TRACKING)
    for given in (
        "nope.yaml",
        "experiments/thesis/nope.yaml",
        "../experiments/x.yaml",
        "thesis/../../pyproject.toml",
        str(tmp_path / "absent.yaml"),
    ):
        assert resources.resolve_spec_path(given) == Path(given)


def test_cli_commands_take_shipped_specs_from_anywhere(tmp_path, monkeypatch, cli):
    monkeypatch.chdir(tmp_path)
    res = cli("validate", TRACKING)
    assert res.exit_code == 0, res.stderr
    assert "6 runs" in res.stdout
    res = cli("design-pi", "--plant", TRACKING, "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["kp"] > 0


def test_missing_spec_is_still_cannot_read_file(tmp_path, monkeypatch, cli):
    monkeypatch.chdir(tmp_path)
    for command in ("run", "validate", "sweep"):
        res = cli(command, "experiments/thesis/nope.yaml")
        assert res.exit_code == 2
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "cannot read file" in lines[0]
        assert "experiments/thesis/nope.yaml" in lines[0]


def test_reproduce_shows_spec_paths_relative_to_the_shipped_folders():
    from msmctl.runner.reproduce import thesis_specs

    specs = thesis_specs()
    assert len(specs) >= 10
    assert resources.shown_path(specs[0]) == f"experiments/thesis/{specs[0].name}"


# --------------------------------------------------------------------------- Dask missing
@pytest.mark.parametrize("command", ["sweep", "sweep-k"])
def test_scheduler_without_dask_is_one_line(tmp_path, monkeypatch, cli, command):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    spec = write_yaml(tmp_path / "tiny.yaml", TINY_SPEC)
    extra = ["--k", "1e5,1e6"] if command == "sweep-k" else []
    res = cli(
        command, spec, *extra, "--scheduler", "tcp://127.0.0.1:8786", "--out", tmp_path / "out"
    )
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [NO_DASK]
    assert res.stdout == "" and not (tmp_path / "out").exists()


def test_scheduler_from_the_environment_without_dask_is_one_line(tmp_path, monkeypatch, cli):
    monkeypatch.setitem(sys.modules, "distributed", None)
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:8786")
    res = cli("sweep", write_yaml(tmp_path / "tiny.yaml", TINY_SPEC), "--out", tmp_path / "o")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "DASK_SCHEDULER_ADDRESS" in lines[0]
    assert "pip install 'msmctl[dask]'" in lines[0]


def test_local_pool_needs_no_dask(tmp_path, monkeypatch, cli):
    monkeypatch.setitem(sys.modules, "distributed", None)
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    res = cli(
        "sweep",
        write_yaml(tmp_path / "tiny.yaml", TINY_SPEC),
        "--workers",
        "1",
        "--out",
        tmp_path / "out",
        "--json",
    )
    assert res.exit_code == 0, res.stderr
    assert [r["status"] for r in json.loads(res.stdout)["runs"]] == ["completed"]


# --------------------------------------------------------------------------- the wheel
def _build_tooling_missing() -> str | None:
    """Why the wheel cannot be built here without downloading anything, or None."""
    try:
        import setuptools
    except ImportError:
        return "setuptools is not installed; pip install -e '.[dev]'"
    if int(setuptools.__version__.split(".")[0]) < 77:
        return (
            f"setuptools {setuptools.__version__} < 77 cannot build the SPDX licence; "
            "pip install -e '.[dev]'"
        )
    for name in BUILD_INPUTS:
        if not (CHECKOUT / name).exists():
            return f"not run from a checkout ({name} missing)"
    return None


def _run(args, cwd: Path, env: dict[str, str], timeout: float = 180) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, f"{args}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    reason = _build_tooling_missing()
    if reason:
        pytest.skip(reason)
    env = {
        k: v
        for k, v in os.environ.items()
        if k
        not in (
            "PYTHONPATH",
            "VIRTUAL_ENV",
            "MSMCTL_CONFIGS",
            "DASK_SCHEDULER_ADDRESS",
            "PYTHONHOME",
        )
    }
    env.update(PYTHONNOUSERSITE="1", NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    # build from a copy, so that build/ and *.egg-info of concurrent builds do not mix
    src = tmp_path / "src"
    src.mkdir()
    for name in BUILD_INPUTS:
        if (CHECKOUT / name).is_dir():
            shutil.copytree(
                CHECKOUT / name,
                src / name,
                ignore=shutil.ignore_patterns(
                    "__pycache__", "*.pyc", "_data", "build", "build-asan"
                ),
            )
        else:
            shutil.copy2(CHECKOUT / name, src / name)
    dist = tmp_path / "dist"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            dist,
            src,
        ],
        cwd=tmp_path,
        env=env,
    )
    (wheel,) = dist.glob("msmctl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("configs", "experiments"):
        for path in (CHECKOUT / folder).rglob("*.yaml"):
            assert f"msmctl/_data/{folder}/{path.relative_to(CHECKOUT / folder)}" in names
    for path in [*(CHECKOUT / "target").glob("*.[ch]"), CHECKOUT / "target" / "Makefile"]:
        assert f"msmctl/_data/target/{path.name}" in names  # msmtarget builds from these
    # data files inside the package itself (the report's thesis values)
    for path in (CHECKOUT / "msmctl").rglob("*.yaml"):
        assert path.relative_to(CHECKOUT).as_posix() in names

    # a fresh venv; msmctl from the wheel, its dependencies from this environment's
    # site-packages through a plain path line (so .pth files there, such as the editable
    # install's finder, are not processed and the checkout's msmctl stays invisible)
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path, env=env)
    py = venv / "bin" / "python"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            py,
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            wheel,
        ],
        cwd=tmp_path,
        env=env,
    )
    site = _run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        cwd=tmp_path,
        env=env,
    ).stdout.strip()
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    # written after the install, so pip never sees the editable msmctl as installed there
    (Path(site) / "_msmctl_test_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    msmctl = venv / "bin" / "msmctl"

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # (a) the installed package, with its own YAML, not the checkout's
    probe = _run(
        [
            py,
            "-c",
            textwrap.dedent("""\
        import json, msmctl
        from msmctl import resources
        from msmctl.runner.reproduce import thesis_specs
        specs = thesis_specs()
        print(json.dumps({"file": msmctl.__file__, "configs": str(resources.configs_dir()),
                          "experiments": str(resources.experiments_dir()),
                          "n_specs": len(specs), "shown": resources.shown_path(specs[0]),
                          "checkout": str(resources.checkout_root())}))
        """),
        ],
        cwd=elsewhere,
        env=env,
    )
    info = json.loads(probe.stdout)
    assert Path(info["file"]).is_relative_to(venv), info
    assert not Path(info["file"]).resolve().is_relative_to(CHECKOUT)
    assert Path(info["configs"]) == Path(info["file"]).parent / "_data" / "configs"
    assert Path(info["experiments"]) == Path(info["file"]).parent / "_data" / "experiments"
    assert info["n_specs"] == len(list((CHECKOUT / "experiments" / "thesis").glob("*.yaml")))
    assert info["shown"].startswith("experiments/thesis/") and info["checkout"] == "None"

    # (b) a shipped spec by its repository path, from a directory where it does not exist
    # (open loop: each closed-loop variant costs this fresh cache a compile; (c) runs one)
    res = _run(
        [msmctl, "run", HYSTERESIS, "--set", "sim.duration=1.0", "--out", "OUT", "--json"],
        cwd=elsewhere,
        env=env,
    )
    runs = json.loads(res.stdout)["runs"]
    assert len(runs) == 4 and {r["status"] for r in runs} == {"completed"}, runs  # its grid
    assert len(list((elsewhere / "OUT").glob("*.h5"))) == 4

    # (c) a user's spec outside the checkout that includes the shipped blocks
    write_yaml(
        elsewhere / "mine.yaml",
        """\
        schema_version: 1
        name: mine
        kind: tracking
        seed: 0
        sim: {fs: 2000.0, duration: 1.0}
        plant: {include: plant/thesis_actuator.yaml}
        sensor: {include: sensor/ideal.yaml}
        controller: {include: controller/thesis_pi.yaml}
        reference: {include: references/sine_0_22mm.yaml}
        window: [0.5, 0.9]
        grid:
          controller.mode: [both]
        """,
    )
    res = _run([msmctl, "run", "mine.yaml", "--out", "MINE", "--json"], cwd=elsewhere, env=env)
    runs = json.loads(res.stdout)["runs"]
    assert [r["status"] for r in runs] == ["completed"], runs

    # (d) the command behind make run
    res = _run([msmctl, "reproduce", "--help"], cwd=elsewhere, env=env)
    assert "--out" in res.stdout and "--workers" in res.stdout
