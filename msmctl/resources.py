"""Where the shipped YAML lives: the ``configs/`` blocks and the runnable ``experiments/``.

Both folders stay at the top of the repository; a wheel carries copies under
``msmctl/_data/`` (see ``setup.py``). An installed msmctl reads its own copies; msmctl run
from its checkout (an editable install) reads the checkout's folders.
"""

from __future__ import annotations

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
