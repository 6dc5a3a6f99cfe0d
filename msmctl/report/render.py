"""Rendering the report's figures: one task per figure, run in worker processes, and
skipped where the PNG already holds the same inputs' hash.

A :class:`FigureTask` is a drawing function of :mod:`msmctl.report.figures` or
:mod:`msmctl.report.figures_thesis` with its arguments, one of them the PNG it writes.
Its inputs' hash (:func:`inputs_hash`) covers the figure code's version (the source of
the modules that draw, and matplotlib's version), the function, and its arguments, a run
file among them by its name, size and modification time: the runs a figure reads, not
their signals, so checking costs a ``stat`` per run. The hash is stored in the PNG itself,
as a ``tEXt`` chunk (:data:`msmctl.report.canvas.INPUTS_KEY`): it is written with the
image, atomically, and a figure copied elsewhere keeps it.

Workers are processes (matplotlib's figures are not thread-safe), each drawing on its own
:class:`matplotlib.figure.Figure` through the Agg PNG writer as in one process: no
backend is switched, and a figure is the same bytes whichever process draws it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from msmctl.report.canvas import _PNG_TEXT, INPUTS_KEY, png_text
from msmctl.report.runs import Run

#: the modules whose source is the figure code's version
_FIGURE_MODULES = ("canvas", "figures", "figures_thesis", "runs", "tables", "render")


@dataclass(frozen=True)
class FigureTask:
    """One figure to draw: ``func(*args)`` writes ``path`` and returns it, or returns None
    (and writes nothing) when the runs do not have what the figure shows."""

    path: Path
    func: Callable[..., Path | None]
    args: tuple[Any, ...]
    #: a relative cost: the dearest figures are started first, so that none is left to
    #: draw alone at the end (not part of the inputs' hash)
    cost: float = field(default=1.0, compare=False)


@lru_cache(maxsize=1)
def code_version() -> str:
    """sha256 of the figure code: the drawing modules' source and matplotlib's version."""
    import matplotlib

    h = hashlib.sha256(matplotlib.__version__.encode())
    here = Path(__file__).parent
    for name in _FIGURE_MODULES:
        h.update((here / f"{name}.py").read_bytes())
    return h.hexdigest()


def _feed(h: Any, value: Any) -> None:
    """Feed ``value`` into the hash ``h`` unambiguously (type tags and lengths)."""
    if isinstance(value, Run):
        st = value.path.stat()
        # the file by name and identity: a moved results folder keeps its figures, a run
        # written again (new size or time) draws them again
        h.update(
            f"run:{value.path.parent.name}/{value.path.name}:{st.st_size}:"
            f"{st.st_mtime_ns};".encode()
        )
    elif isinstance(value, Path):
        h.update(f"path:{value.name};".encode())
    elif isinstance(value, dict):
        h.update(f"dict:{len(value)}:".encode())
        for k in sorted(value, key=repr):
            _feed(h, k)
            _feed(h, value[k])
    elif isinstance(value, list | tuple | set | frozenset):
        items = sorted(value, key=repr) if isinstance(value, set | frozenset) else value
        h.update(f"{type(value).__name__}:{len(items)}:".encode())
        for v in items:
            _feed(h, v)
    elif isinstance(value, np.ndarray):
        h.update(f"array:{value.dtype}:{value.shape}:".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(f"{type(value).__name__}:".encode())
        _feed(h, {f.name: getattr(value, f.name) for f in dataclasses.fields(value)})
    else:
        h.update(f"{type(value).__name__}:{value!r};".encode())


def inputs_hash(task: FigureTask) -> str:
    """The hash of what ``task``'s figure is drawn from (module docstring)."""
    h = hashlib.sha256(code_version().encode())
    h.update(f"{task.func.__module__}.{task.func.__qualname__}:".encode())
    _feed(h, task.args)
    return h.hexdigest()


def _draw(task: FigureTask, digest: str) -> tuple[Path | None, str | None]:
    """Draw one figure with its inputs' hash in the PNG: ``(path or None, problem)``."""
    token = _PNG_TEXT.set({INPUTS_KEY: digest})
    try:
        return task.func(*task.args), None
    except Exception as exc:  # one figure must not cost the others, nor the tables
        return None, f"figures: {task.path.name}: {type(exc).__name__}: {exc}"
    finally:
        _PNG_TEXT.reset(token)


def default_workers() -> int:
    """The processes figures are drawn in by default: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _context():
    # fork: a worker starts with the report's modules already imported (a spawned one
    # would import matplotlib, numpy and msmctl again, for seconds)
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else None)


@dataclass
class Rendered:
    """What :func:`render` did: the figures in task order, and how many it drew."""

    figures: list[Path]
    drawn: int
    kept: int


def render(
    tasks: Sequence[FigureTask], workers: int | None = None, problems: list[str] | None = None
) -> Rendered:
    """Draw the figures whose PNG is missing or holds another inputs' hash.

    Parameters
    ----------
    tasks : sequence of FigureTask
        The figures, in the report's order.
    workers : int, optional
        Processes to draw in (default :func:`default_workers`); 1 draws here, in order.
    problems : list of str, optional
        Appended to: one line per figure that failed.

    Returns
    -------
    Rendered
        The figures that exist (kept or drawn), in task order.
    """
    problems = [] if problems is None else problems
    digests = [inputs_hash(t) for t in tasks]
    out: list[Path | None] = [None] * len(tasks)
    todo = []
    for i, (task, digest) in enumerate(zip(tasks, digests, strict=True)):
        if png_text(task.path, INPUTS_KEY) == digest:
            out[i] = task.path
        else:
            todo.append(i)
    kept = len(tasks) - len(todo)
    n = min(workers or default_workers(), len(todo))
    results: list[tuple[Path | None, str | None]] | None = None
    if n > 1:
        # imported once here, not once per forked worker
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401

        first = sorted(todo, key=lambda i: -tasks[i].cost)  # stable: the report's order
        try:
            with ProcessPoolExecutor(max_workers=n, mp_context=_context()) as pool:
                done = dict(
                    zip(
                        first,
                        pool.map(
                            _draw,
                            [tasks[i] for i in first],
                            [digests[i] for i in first],
                            chunksize=1,
                        ),
                        strict=True,
                    )
                )
            results = [done[i] for i in todo]
        except (BrokenProcessPool, OSError) as exc:  # e.g. a worker killed: draw here
            problems.append(f"figures: worker processes failed ({exc}); drawn in one")
            results = None
    if results is None:
        results = [_draw(tasks[i], digests[i]) for i in todo]
    for i, (path, problem) in zip(todo, results, strict=True):
        out[i] = path
        if problem:
            problems.append(problem)
    drawn = sum(out[i] is not None for i in todo)
    return Rendered([p for p in out if p is not None], drawn, kept)
