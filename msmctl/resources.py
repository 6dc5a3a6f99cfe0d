"""Where the shipped YAML lives: the ``configs/`` blocks and the runnable ``experiments/``.

Both folders stay at the top of the repository; a wheel carries copies under
``msmctl/_data/`` (see ``setup.py``). An installed msmctl reads its own copies; msmctl run
from its checkout (an editable install) reads the checkout's folders.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def shipped_dir(name: str) -> Path:
    """The shipped folder ``name`` (``configs`` or ``experiments``): the wheel's copy if
    there is one, else the checkout's."""
    inside = _PACKAGE / "_data" / name
    return inside if inside.is_dir() else _PACKAGE.parent / name


def configs_dir() -> Path:
    """The shared ``configs/`` blocks that ``include:`` falls back to."""
    return shipped_dir("configs")


def experiments_dir() -> Path:
    """The runnable specs (``experiments/thesis/`` reproduces the thesis)."""
    return shipped_dir("experiments")


def checkout_root() -> Path | None:
    """The repository msmctl runs from, if it runs from its own checkout."""
    root = _PACKAGE.parent
    return root if (root / ".git").exists() and (root / "pyproject.toml").is_file() else None


def resolve_spec_path(path: str | os.PathLike) -> Path:
    """The spec file a command line names, found among the shipped specs if need be.

    ``msmctl run experiments/thesis/x.yaml`` works from any directory: a path that exists
    is used as it is; a relative one that does not, written as ``experiments/thesis/x.yaml``
    or ``thesis/x.yaml``, names the shipped spec :func:`experiments_dir` ``/thesis/x.yaml``
    if there is one.

    Parameters
    ----------
    path : str or path-like
        The path given on the command line.

    Returns
    -------
    Path
        The existing file, the shipped spec, or ``path`` unchanged (so that reading it
        fails with the usual "cannot read file" error naming what the user wrote).
    """
    given = Path(path)
    if given.exists() or given.is_absolute():
        return given
    parts = given.parts
    candidates = [parts[1:]] if parts[:1] == ("experiments",) and len(parts) > 1 else []
    candidates.append(parts)  # "thesis/x.yaml", relative to the experiments folder
    root = experiments_dir()
    for rel in candidates:
        if ".." in rel:  # only files inside the shipped folder
            continue
        candidate = root.joinpath(*rel)
        if candidate.is_file():
            return candidate
    return given


def shown_path(path: str | os.PathLike) -> str:
    """``path`` as messages show it: relative to the checkout or to the shipped folders'
    parent (``experiments/thesis/x.yaml``) where it lies inside one, else absolute."""
    resolved = Path(path).resolve()
    for base in (checkout_root(), experiments_dir().parent):
        if base is not None and resolved.is_relative_to(base):
            return str(resolved.relative_to(base))
    return str(resolved)
