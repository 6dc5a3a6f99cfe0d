"""The docs: the site builds with no warning, and every shell command of README.md and of
the docs' quick start runs.

Commands run in one temporary directory shared by the whole module, in document order
(the quick start page first), so nothing is written into the repository and a later
command (``msmctl report results/``) sees what the earlier ones wrote. ``msmctl`` resolves
a spec path that does not exist in that directory to the shipped spec, so the documents'
paths work as written. A command that cannot run inside the suite is checked another way,
and ``CHECKS`` says why in one line.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import tomllib
import typing
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

ROOT = Path(__file__).resolve().parents[1]
#: the documents whose shell commands are run, in order: the README's quick start repeats
#: the quick start page's runs, so they are cached by then and its report redraws nothing
DOCUMENTS = ("docs/quickstart.md", "README.md")
#: the longest a README may be (issue #24: "at most ~150 lines")
README_MAX_LINES = 160
#: how a command that cannot run inside the suite is checked instead
CHECKS = {
    "make": "make -n TARGET: the target exists (make test would recurse, make run takes minutes)",
    "pip": "every extra named exists in pyproject.toml and its packages are installed here",
    "venv": "python -m venv --without-pip DIR in the temporary directory (no download)",
    "activate": "the activate script exists; the commands run with its bin/ first on PATH",
}
#: what the API reference must document (issue #24's done-means)
API_NAMES = (
    "api.run_spec",
    "api.load_spec",
    "store.read_run",
    "store.RunRecord",
    "blocks.hysteresis.base.HysteresisModel",
    "blocks.hysteresis.preisach.Preisach",
    "blocks.hysteresis.piecewise.PiecewiseActuator",
    "blocks.hysteresis.kp.KP",
)
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.M | re.S)
SHELLS = ("bash", "sh", "shell", "console")


def shell_commands(text: str) -> list[str]:
    """The commands of a Markdown text's bash/sh/console blocks, continuation lines joined.

    In a ``console`` block only the lines after a ``$`` prompt are commands.
    """
    out: list[str] = []
    for lang, body in FENCE.findall(text):
        if lang not in SHELLS:
            continue
        lines = body.replace("\\\n", " ").splitlines()
        for line in lines:
            line = line.strip()
            if lang == "console":
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            if line and not line.startswith("#"):
                out.append(line)
    return out


def _parts(command: str) -> list[list[str]]:
    """The simple commands of ``a && b``, each tokenised with its comment dropped."""
    tokens = shlex.split(command, comments=True)
    parts, cur = [], []
    for tok in tokens:
        if tok == "&&":
            parts.append(cur)
            cur = []
        else:
            cur.append(tok)
    return [p for p in [*parts, cur] if p]


def _check_pip(args: list[str]) -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    targets = [a for a in args[args.index("install") + 1 :] if not a.startswith("-")]
    assert targets, f"pip install without a target: {args}"
    for target in targets:
        m = re.fullmatch(r"\.(?:\[([\w,-]+)\])?", target)
        assert m, f"pip install {target}: the docs install the checkout ('.' or '.[extra]')"
        requirements = list(project["dependencies"])
        for extra in filter(None, (m.group(1) or "").split(",")):
            assert extra in extras, f"pip install {target}: no extra {extra!r} in pyproject"
            requirements += extras[extra]
        for req in requirements:
            name = re.split(r"[\s<>=!~;\[]", req, maxsplit=1)[0]
            try:
                metadata.distribution(name)
            except metadata.PackageNotFoundError:
                pytest.fail(f"pip install {target}: {name} is not installed here")


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        args,
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def _special(args: list[str]) -> bool:
    name = Path(args[0]).name
    return (
        args[0] in (".", "source")
        or name == "make"
        or name.startswith("pip")
        or (name.startswith("python") and args[1:2] == ["-m"] and args[2:3] in (["pip"], ["venv"]))
    )


def check_command(command: str, workdir: Path, env: dict[str, str]) -> None:
    """Run ``command`` in ``workdir`` (or check it the way ``CHECKS`` says); fail loudly."""
    parts = _parts(command)
    if not any(_special(args) for args in parts):
        _assert_ok(command, _run(["bash", "-c", command], workdir, env))
        return
    for args in parts:
        name = Path(args[0]).name
        if name == "make":
            _assert_ok(command, _run(["make", "-n", *args[1:]], ROOT, env))
        elif name.startswith("pip") or args[1:3] == ["-m", "pip"]:
            _check_pip(args)
        elif name.startswith("python") and args[1:3] == ["-m", "venv"]:
            _assert_ok(
                command,
                _run([sys.executable, "-m", "venv", "--without-pip", *args[3:]], workdir, env),
            )
        elif args[0] in (".", "source"):
            assert args[1:] == [".venv/bin/activate"], f"activates what? {command}"
            assert (Path(sys.executable).parent / "activate").is_file(), CHECKS["activate"]
        else:
            _assert_ok(command, _run(["bash", "-c", shlex.join(args)], workdir, env))


def _assert_ok(command: str, result: subprocess.CompletedProcess) -> None:
    assert result.returncode == 0, (
        f"{command!r} exited {result.returncode}\n--- stdout\n{result.stdout[-3000:]}"
        f"\n--- stderr\n{result.stderr[-3000:]}"
    )


COMMANDS = [
    (doc, i, cmd)
    for doc in DOCUMENTS
    for i, cmd in enumerate(shell_commands((ROOT / doc).read_text()))
]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("docs-commands")


@pytest.fixture(scope="module")
def env() -> dict[str, str]:
    env = dict(os.environ)
    # what ". .venv/bin/activate" does for the commands after it
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    # under make test, the outer make's flags (its jobserver) are not this make -n's
    for name in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL"):
        env.pop(name, None)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".pytest_cache" / "numba"))
    env.setdefault("MSMCTL_NUMBA_CACHE", "1")
    env.setdefault("COLUMNS", "120")
    return env


def test_documents_have_commands() -> None:
    for doc in DOCUMENTS:
        assert any(d == doc for d, _, _ in COMMANDS), f"{doc}: no shell command found"


# slow: together they run the quick start's experiments and report (about a minute)
@pytest.mark.slow
@pytest.mark.parametrize(
    ("doc", "index", "command"), COMMANDS, ids=[f"{d}:{i}" for d, i, _ in COMMANDS]
)
def test_command_runs(
    doc: str, index: int, command: str, workdir: Path, env: dict[str, str]
) -> None:
    check_command(command, workdir, env)


@pytest.mark.slow
def test_readme_spec_validates(workdir: Path, env: dict[str, str]) -> None:
    """The README's one spec is a valid spec as written."""
    specs = [
        body
        for lang, body in FENCE.findall((ROOT / "README.md").read_text())
        if lang == "yaml" and "schema_version" in body
    ]
    assert len(specs) == 1
    (workdir / "readme_spec.yaml").write_text(specs[0])
    check_command("msmctl validate readme_spec.yaml", workdir, env)


def test_readme_length() -> None:
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines"


def test_readme_links_resolve() -> None:
    """mkdocs checks the site's links; the README is outside it, so its relative links are
    checked here."""
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    assert links
    for link in links:
        if "://" not in link:
            assert (ROOT / link).exists(), f"README.md links to a missing {link}"


def _spec_keys(tp: Any, seen: set[type], keys: dict[str, str]) -> dict[str, str]:
    """Every key of the spec schema under ``tp`` -> the block that has it."""
    if typing.get_origin(tp) is not None:  # Annotated, Union, list, dict, ...
        for arg in typing.get_args(tp):
            _spec_keys(arg, seen, keys)
    elif isinstance(tp, type) and issubclass(tp, BaseModel) and tp not in seen:
        seen.add(tp)
        for name, field in tp.model_fields.items():
            keys.setdefault(field.alias or name, tp.__name__)
            _spec_keys(field.annotation, seen, keys)
    return keys


def test_spec_reference_names_every_key() -> None:
    """docs/spec.md names every key of every kind in a code span: a key added to the schema
    is documented too."""
    from msmctl.spec.schema import ExperimentSpec

    words: set[str] = set()
    for span in re.findall(r"`([^`]+)`", (ROOT / "docs" / "spec.md").read_text()):
        words.update(re.findall(r"[A-Za-z_]\w*", span))
    keys = _spec_keys(ExperimentSpec, set(), {})
    assert len(keys) > 50
    missing = {k: block for k, block in keys.items() if k not in words}
    assert not missing, f"docs/spec.md does not name these keys (key: block): {missing}"


def test_cli_reference_names_every_option() -> None:
    """docs/cli.md has a section per command that names each of its options."""
    import typer

    from msmctl.cli.app import app

    doc = (ROOT / "docs" / "cli.md").read_text()
    missing = {}
    for name, command in typer.main.get_command(app).commands.items():
        section = re.search(rf"### `msmctl {re.escape(name)}`(.*?)(?=\n##|\Z)", doc, re.S)
        assert section, f"docs/cli.md has no section for msmctl {name}"
        opts = [o for p in command.params for o in p.opts if o.startswith("--")]
        missing[name] = [o for o in opts if o != "--help" and o not in section.group(1)]
    assert not any(missing.values()), f"docs/cli.md does not name these options: {missing}"


def test_broken_command_fails(workdir: Path, env: dict[str, str]) -> None:
    """The checks can fail: a command that does not exist, a make target that does not,
    an extra that does not."""
    for command in (
        "msmctl no-such-command",
        "make no-such-target",
        "pip install '.[no-such-extra]'",
    ):
        with pytest.raises(AssertionError):
            check_command(command, workdir, env)


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    """``make docs``'s build, into a temporary directory: any warning fails it."""
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    assert "WARNING" not in log, log
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in API_NAMES:
        assert f'id="msmctl.{name}"' in api, f"the API reference lacks {name}"
