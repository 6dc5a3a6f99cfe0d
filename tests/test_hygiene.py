"""Code hygiene under ``msmctl/`` (issue #24): comments and docstrings carry reasons, not
history, and modules, functions and kernels stay a size a maintainer can read.

* No comment or docstring quotes a measured time (a figure in ns, µs or ms), a speed-up
  ("3x faster"), "took ... here", "measured" with a figure, a calendar date or a machine
  name: numbers like those go to ``benchmarks/RESULTS.md`` (written by the benchmark
  scripts) and history to ``CHANGELOG.md``; the comment keeps the reason and names the
  benchmark. Specification figures (the plant's delay, a protocol's deadline) are allowed
  by :data:`SPEC_FIGURES`, each with its reason.
* No module over :data:`MAX_MODULE_LINES` lines, no function over
  :data:`MAX_FUNCTION_LINES` lines and no ``@njit`` kernel over :data:`MAX_KERNEL_ARGS`
  arguments, except those :data:`LONG_FUNCTIONS` and :data:`WIDE_KERNELS` name, each with
  its reason.

Only comments (``tokenize``) and docstrings or other bare string statements (``ast``) are
scanned, never string literals used as values (a CLI message may well say "ms"). Each
check is also run on a temporary file that breaks it, so a checker that cannot fail fails.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "msmctl"

MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 100
MAX_KERNEL_ARGS = 20

#: a number, optionally a range or "a -> b" pair of them ("2.7 -> 15.3", "45-80", "~6")
_NUM = r"~?\d+(?:\.\d+)?(?:\s*(?:-|–|->|to)\s*~?\d+(?:\.\d+)?)?"
_TIME_UNIT = r"(?:ns|µs|μs|us|ms)"
_MONTH = (
    r"(?:January|February|March|April|May|June|July|August|September|October"
    r"|November|December|(?:Jan|Feb|Mar|Apr|Jun|Jul|Aug|Sep|Sept|Oct|Nov|Dec)\.?)"
)
#: (name, pattern) of the history a comment or docstring must not carry
HISTORY_PATTERNS: list[tuple[str, re.Pattern[str]]] = [
    ("time figure", re.compile(rf"(?<![\w.]){_NUM}\s?{_TIME_UNIT}(?![\w])")),
    (
        "speed-up",
        re.compile(
            rf"(?<![\w.]){_NUM}\s?(?:x|×|times)\s+(?:faster|slower|sooner|quicker|speed-?up)\b"
            rf"|\b(?:faster|slower|speed-?up)\s+(?:of\s+|by\s+)?~?\d+(?:\.\d+)?\s?(?:x|×)(?!\w)",
            re.IGNORECASE,
        ),
    ),
    ("took ... here", re.compile(r"\btook\b[^.;]*\bhere\b", re.IGNORECASE)),
    (
        "measured with a figure",
        re.compile(
            r"\bmeasured\b\s*(?::|here\b|on\s+(?:the\s+)?(?:Fig|Table|this|my|our|an?\s))"
            rf"|\bmeasured\b[^.;]*?(?<![\w.]){_NUM}\s?(?:%|x\b|×|{_TIME_UNIT}\b|s\b)",
            re.IGNORECASE,
        ),
    ),
    (
        "calendar date",
        re.compile(
            r"\b(?:19|20)\d{2}[-/](?:0[1-9]|1[0-2])[-/](?:0[1-9]|[12]\d|3[01])\b"
            rf"|\b{_MONTH}\s+(?:\d{{1,2}},?\s+)?(?:19|20)\d{{2}}\b"
            rf"|\b\d{{1,2}}\s+{_MONTH}\s+(?:19|20)\d{{2}}\b"
        ),
    ),
    (
        "machine name",
        re.compile(r"\b(?:EPYC|Xeon|Ryzen|Threadripper|Core\s+i[3579]|Apple\s+M[1-4])\b"),
    ),
]

#: figures in ns/µs/ms that are specification, not measurement: (phrase, reason). A time
#: figure is allowed where one of these phrases contains it.
SPEC_FIGURES: list[tuple[str, str]] = [
    ("2 ms delay", "the actuator's input delay, exp(-0.002 s) of thesis eq. 2.5"),
    ("2 ms input delay", "the same delay of eq. 2.5, named as G's input delay"),
    ("G's ~40 ms", "the memory of the thesis's G (eq. 2.5): a property of the model"),
]

#: functions allowed over MAX_FUNCTION_LINES: (module path under msmctl/, qualified name)
#: -> reason
LONG_FUNCTIONS: dict[tuple[str, str], str] = {}

#: kernels allowed over MAX_KERNEL_ARGS arguments: (module path, name) -> reason
WIDE_KERNELS: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Hit:
    """One violation: where, which check, and the text that broke it."""

    path: str
    line: int
    check: str
    text: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.check}: {self.text!r}"


def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix()


def prose(source: str) -> list[tuple[int, str]]:
    """``(line, text)`` of every comment and every bare string statement in ``source``.

    Bare string statements are docstrings (module, class, function) and strings written
    as comments; a string that is assigned, passed or returned is a value and is skipped.
    A docstring is split into its lines so that a hit reports the line it is on.
    """
    out: list[tuple[int, str]] = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
    for node in ast.walk(ast.parse(source)):
        if (
            isinstance(node, ast.Expr)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            for i, line in enumerate(node.value.value.splitlines()):
                out.append((node.lineno + i, line))
    return sorted(out)


def _spec_allowed(text: str, start: int, end: int) -> bool:
    for phrase, _reason in SPEC_FIGURES:
        for m in re.finditer(re.escape(phrase), text):
            if m.start() <= start and end <= m.end():
                return True
    return False


def history_hits(path: Path, root: Path) -> list[Hit]:
    """Comments and docstrings in ``path`` that quote measurements, dates or machines."""
    hits = []
    for line, text in prose(path.read_text(encoding="utf-8")):
        for check, pattern in HISTORY_PATTERNS:
            for m in pattern.finditer(text):
                if check == "time figure" and _spec_allowed(text, m.start(), m.end()):
                    continue
                hits.append(Hit(_rel(path, root), line, check, text.strip()))
                break
    return hits


def _functions(tree: ast.AST) -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """Every function in ``tree`` with its qualified name (``Class.method``, ``f.inner``)."""
    out = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                out.append((name, child))
                visit(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(tree, "")
    return out


def _is_njit(decorator: ast.expr) -> bool:
    target = decorator.func if isinstance(decorator, ast.Call) else decorator
    if isinstance(target, ast.Attribute):
        return target.attr in {"njit", "jit"}
    return isinstance(target, ast.Name) and target.id in {"njit", "jit"}


def _n_args(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    return (
        len(a.posonlyargs)
        + len(a.args)
        + len(a.kwonlyargs)
        + (a.vararg is not None)
        + (a.kwarg is not None)
    )


def size_hits(path: Path, root: Path) -> list[Hit]:
    """Modules, functions and ``@njit`` kernels in ``path`` over their limits."""
    rel = _rel(path, root)
    source = path.read_text(encoding="utf-8")
    hits = []
    n_lines = len(source.splitlines())
    if n_lines > MAX_MODULE_LINES:
        hits.append(Hit(rel, 1, "module length", f"{n_lines} lines"))
    for name, fn in _functions(ast.parse(source)):
        length = fn.end_lineno - fn.lineno + 1
        if length > MAX_FUNCTION_LINES and (rel, name) not in LONG_FUNCTIONS:
            hits.append(Hit(rel, fn.lineno, "function length", f"{name}: {length} lines"))
        n_args = _n_args(fn)
        if (
            any(_is_njit(d) for d in fn.decorator_list)
            and n_args > MAX_KERNEL_ARGS
            and (rel, name) not in WIDE_KERNELS
        ):
            hits.append(Hit(rel, fn.lineno, "kernel arguments", f"{name}: {n_args}"))
    return hits


def _modules(root: Path) -> list[Path]:
    return sorted(root.rglob("*.py"))


def _report(hits: list[Hit]) -> str:
    return f"{len(hits)} hit(s):\n" + "\n".join(str(h) for h in hits)


def test_no_history_in_comments_or_docstrings() -> None:
    hits = [h for p in _modules(ROOT) for h in history_hits(p, ROOT.parent)]
    assert not hits, _report(hits)


def test_module_function_and_kernel_sizes() -> None:
    hits = [h for p in _modules(ROOT) for h in size_hits(p, ROOT.parent)]
    assert not hits, _report(hits)


def test_allowlists_name_existing_code_with_a_reason() -> None:
    """A stale allowlist entry would silently allow the next long function of that name."""
    for (rel, name), reason in {**LONG_FUNCTIONS, **WIDE_KERNELS}.items():
        assert reason.strip(), (rel, name)
        path = ROOT.parent / rel
        assert path.is_file(), rel
        names = {n for n, _ in _functions(ast.parse(path.read_text(encoding="utf-8")))}
        assert name in names, f"{rel}: no function {name}"
    texts = [t for p in _modules(ROOT) for _, t in prose(p.read_text(encoding="utf-8"))]
    for phrase, reason in SPEC_FIGURES:
        assert phrase.strip() and reason.strip(), phrase
        assert any(phrase in t for t in texts), f"no comment or docstring says {phrase!r}"


# ------------------------------------------------------------------- the checkers can fail

_BAD_PROSE = {
    "time figure": "# the step took 0.1 ms per sample",
    "time figure (range)": "# cost 245-335 ns per sample",
    "time figure (µs)": '"""Each call costs ~12 µs."""',
    "speed-up": "# 3x faster than the loop",
    "speed-up (decimal)": "# made it 3.9x slower",
    "took ... here": "# it took a while here",
    "measured with a figure": "# measured: an unconditional store costs 11 % on the loop",
    "measured on": "# a small step (measured on the Fig. 5.9 steps)",
    "calendar date": "# fixed on 2026-12-12",
    "calendar date (words)": "# as of March 3, 2025",
    "calendar date (abbreviated)": "# see the run of 12 Dec. 2026",
    "machine name": "# on this AMD EPYC machine",
}


@pytest.mark.parametrize("case", sorted(_BAD_PROSE))
def test_history_checker_fails_on_a_violation(tmp_path: Path, case: str) -> None:
    body = _BAD_PROSE[case]
    if body.startswith('"""'):
        src = f"def f():\n    {body}\n    return 1\n"
    else:
        src = f"x = 1  {body}\n"
    path = tmp_path / "bad.py"
    path.write_text(src, encoding="utf-8")
    hits = history_hits(path, tmp_path)
    assert len(hits) == 1 and hits[0].line in (1, 2), hits


def test_history_checker_skips_values_and_reasons(tmp_path: Path) -> None:
    """String values may carry units; a comment may keep its reason and name a benchmark."""
    path = tmp_path / "ok.py"
    path.write_text(
        'MSG = "deadline missed by 3 ms"\n'
        "print(f'{1.5} ms')\n"
        "# an inlined helper puts reference counting into the loop (benchmarks/bench_loop.py)\n"
        "# the measured position, as on the hardware backend\n"
        "# a time constant in s; 630 relays; step 2\n"
        "# Fig. 4.8 of the 2019 thesis; Table 5.2 at 2 kHz; a Mark 2 rig\n",
        encoding="utf-8",
    )
    assert history_hits(path, tmp_path) == []


def test_spec_figures_are_allowed_only_by_their_phrase(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(f"{__name__}.SPEC_FIGURES", [("the 2 ms delay", "the plant's")])
    path = tmp_path / "spec.py"
    path.write_text("# G and the 2 ms delay\n# took 2 ms\n", encoding="utf-8")
    assert [h.line for h in history_hits(path, tmp_path)] == [2]


def test_size_checker_fails_on_violations(tmp_path: Path) -> None:
    long_body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    wide = ", ".join(f"a{i}" for i in range(MAX_KERNEL_ARGS + 1))
    ok = ", ".join(f"a{i}" for i in range(MAX_KERNEL_ARGS))
    src = (
        f"def long():\n{long_body}\n\n\n"
        f"@njit(inline='always')\ndef wide({wide}):\n    return a0\n\n\n"
        f"@njit\ndef fine({ok}):\n    return a0\n\n\n"
        f"def not_a_kernel({wide}):\n    return a0\n"
    )
    src += "\n" * (MAX_MODULE_LINES - len(src.splitlines()) + 1)
    path = tmp_path / "big.py"
    path.write_text(src, encoding="utf-8")
    checks = sorted((h.check, h.text.split(":")[0]) for h in size_hits(path, tmp_path))
    assert checks == [
        ("function length", "long"),
        ("kernel arguments", "wide"),
        ("module length", f"{MAX_MODULE_LINES + 1} lines"),
    ]
