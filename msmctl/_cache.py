"""Values derived from a spec alone, computed once per distinct input: in the process, and
on disk beside numba's cache (``$XDG_CACHE_HOME/msmctl/<namespace>/``, default
``~/.cache``), so a later process, a grid's other points or a worker read them instead of
computing them again.

An entry is a small JSON file named by the SHA-256 of its inputs, of the source of the
code that computes it (a change to that code is a new key, never a stale answer) and of
what its last bits may depend on beside that: the numpy and scipy versions and the CPU (a
cache directory shared between machines keeps one entry per kind of machine). Each is
written to a temporary file in the same directory and renamed into place, so concurrent
processes computing the same entry each write a complete file and a reader never sees a
partial one. JSON keeps floats exact (``repr`` round-trips) and spells ``inf`` and ``nan``.
Without a writable cache directory the values are computed and kept in the process only.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

#: in-process entries: (namespace, key) -> value
_MEMORY: dict[tuple[str, str], Any] = {}
#: the code version of each set of source files, hashed once per process
_VERSIONS: dict[tuple[str, ...], str] = {}
#: set to False in a process that must not touch the disk cache (tests may)
ENABLED = {"disk": os.environ.get("MSMCTL_DISK_CACHE", "1") != "0"}


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/msmctl`` (default ``~/.cache/msmctl``): the root numba's cache
    shares (:func:`msmctl._numba.default_cache_dir`)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "msmctl"


def _environment() -> str:
    """numpy's and scipy's versions, the machine and the CPU's model name and flags."""
    import importlib.metadata as md
    import platform

    import numpy as np

    try:
        scipy_version = md.version("scipy")
    except md.PackageNotFoundError:
        scipy_version = "none"
    cpu = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    cpu += line
                if line.strip() == "":  # the first CPU's block is enough
                    break
    except OSError:
        pass
    return f"{np.__version__}|{scipy_version}|{platform.machine()}|{cpu}"


def code_version(modules: Iterable[str]) -> str:
    """A hash of the source files of ``modules`` (dotted msmctl module names, or paths
    relative to the package): part of every key computed by that code."""
    names = tuple(sorted(modules))
    version = _VERSIONS.get(names)
    if version is None:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256(_environment().encode())
        for name in names:
            rel = name.removeprefix("msmctl.").replace(".", "/")
            path = root / rel / "__init__.py" if (root / rel).is_dir() else root / f"{rel}.py"
            files = sorted(path.parent.rglob("*.py")) if path.name == "__init__.py" else [path]
            for f in files:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
        version = _VERSIONS[names] = h.hexdigest()[:16]
    return version


def key_of(inputs: Any, version: str) -> str:
    """The entry name of ``inputs`` (JSON-able: numbers, strings, lists, dicts) computed by
    code of ``version``."""
    text = json.dumps([version, inputs], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _read(path: Path) -> Any | None:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)["value"]
    except (OSError, ValueError, KeyError, TypeError):  # absent, partial from an old
        return None  # version, or not ours: recompute


def _write(path: Path, value: Any) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump({"value": value}, fh)
            os.replace(tmp, path)  # atomic: a reader sees the old entry or the new one
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
    except OSError as exc:  # a read-only or full cache costs time, never a result
        print(
            f"msmctl: note: cache entry {path} not written ({exc.strerror or exc})", file=sys.stderr
        )


def memo(namespace: str, inputs: Any, version: str, compute: Callable[[], Any]) -> Any:
    """``compute()``, once per distinct ``inputs`` and code ``version``: from this process,
    else from the disk cache, else computed and stored in both.

    Parameters
    ----------
    namespace : str
        The cache's sub-directory (one per kind of value).
    inputs : object
        Everything the value depends on, JSON-able.
    version : str
        :func:`code_version` of the code that computes it.
    compute : callable
        Returns the value, JSON-able (floats, ints, strings, lists, dicts).

    Returns
    -------
    object
        The value as JSON gives it back (lists for tuples).
    """
    key = key_of(inputs, version)
    value = _MEMORY.get((namespace, key))
    if value is not None:
        return value
    path = cache_root() / namespace / f"{key}.json"
    if ENABLED["disk"]:
        value = _read(path)
    if value is None:
        # through JSON even when computed here: the same value whichever way it came
        value = json.loads(json.dumps(compute()))
        if ENABLED["disk"]:
            _write(path, value)
    _MEMORY[(namespace, key)] = value
    return value
