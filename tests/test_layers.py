"""The package's layers (docs/maintainers.md, "The layers"): every msmctl import, at module
level or inside a function, goes to the same or a lower layer; there are no import cycles; and the
backends, which are transport only, never import the spec layer, the kinds or the factory.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "msmctl"

#: the layers, lowest first: a module may import from its own row and the rows above it
LAYERS: list[tuple[str, ...]] = [
    (
        "msmctl._version",
        "msmctl.errors",
        "msmctl.thesis",
        "msmctl._numba",
        "msmctl._cache",
        "msmctl.resources",
        "msmctl.provenance",
    ),
    ("msmctl.signals", "msmctl.safety"),
    (
        "msmctl.blocks.hysteresis",
        "msmctl.blocks.lti",
        "msmctl.blocks.sensor",
        "msmctl.blocks.pi",
        "msmctl.blocks.feedforward",
        "msmctl.blocks.identifier",
        "msmctl.blocks.loop",
        "msmctl.blocks",
    ),
    ("msmctl.identification",),
    ("msmctl.spec",),  # a spec's identifier builds its estimator (spec.identifier)
    ("msmctl.design",),
    ("msmctl.store",),
    ("msmctl.backends",),
    ("msmctl.build",),
    ("msmctl.kinds",),
    ("msmctl.runner",),
    ("msmctl.report",),
    ("msmctl.runner.reproduce", "msmctl.api"),  # runs, then the report
    ("msmctl.cli", "msmctl.__main__", "msmctl"),
]
#: (importer prefix, imported prefix) pairs that the ranks alone would allow
FORBIDDEN = [
    ("msmctl.backends", "msmctl.spec"),
    ("msmctl.backends", "msmctl.kinds"),
    ("msmctl.backends", "msmctl.build"),
]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """msmctl modules imported anywhere in ``path`` (``from pkg import sub`` names ``sub``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "msmctl")
        elif (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and node.module
            and node.module.split(".")[0] == "msmctl"
        ):
            subs = [f"{node.module}.{a.name}" for a in node.names]
            found = [s for s in subs if s in MODULES]
            out.update(found)
            if len(found) < len(subs):  # names defined in the module itself
                out.add(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            raise AssertionError(f"{path}: relative import (msmctl uses absolute imports)")
    return out


GRAPH = {name: _imports(path) - {name} for name, path in MODULES.items()}


def _rank(module: str) -> int:
    best, rank = -1, None
    for i, row in enumerate(LAYERS):
        for prefix in row:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    if rank is None:
        raise AssertionError(f"{module} is in no layer: add it to LAYERS (and docs/maintainers.md)")
    return rank


def test_every_module_has_a_layer():
    for module in MODULES:
        _rank(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_to_the_same_or_a_lower_layer(module):
    rank = _rank(module)
    upward = sorted(d for d in GRAPH[module] if _rank(d) > rank)
    assert not upward, f"{module} (layer {rank}) imports from higher layers: {upward}"


def test_backends_never_see_a_spec():
    bad = [
        (m, d)
        for m, deps in GRAPH.items()
        for d in deps
        for a, b in FORBIDDEN
        if (m == a or m.startswith(a + ".")) and (d == b or d.startswith(b + "."))
    ]
    assert not bad


def test_no_import_cycles():
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(GRAPH.get(m, ())):
            if state.get(d) == 1:
                cycle = stack[stack.index(d) :] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d in GRAPH and d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_the_checker_sees_a_planted_violation(tmp_path):
    # the checker itself: a backend importing the spec layer is caught
    planted = tmp_path / "bad.py"
    planted.write_text(
        "from msmctl.spec.compose import load_runs\n"
        "def f():\n    from msmctl.build import build_model\n"
    )
    deps = _imports(planted)
    assert deps == {"msmctl.spec.compose", "msmctl.build"}
    assert any(_rank(d) > _rank("msmctl.backends.udp") for d in deps)
