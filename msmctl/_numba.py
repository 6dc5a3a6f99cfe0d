"""The one place where numba options live.

``cache=True`` so a second process compiles nothing; no ``fastmath``: relay switching at
thresholds must not depend on reordered arithmetic; ``nogil`` so kernels can run in threads.

Step functions that the closed loop calls every sample are ``@njit(inline="always")``:
numba passes each array argument as its seven struct fields, so a call to a step function
over several state arrays costs more than its arithmetic. An inlined body must stay free
of array slices, allocations and branchy helpers that are themselves inlined more than once
(e.g. the piecewise model's ``_interp_flat``, left as a plain call): those put reference
counting into the caller's loop (measured: 45-80 ns per sample instead of 6). Measured on
the closed loop of ``benchmarks/bench_loop.py``: 107 ms before these rules, 36 ms after.

numba's on-disk cache is keyed by the source file of the *outer* function only: a change
in a kernel it calls from another module would leave a stale cached loop behind. So,
unless ``NUMBA_CACHE_DIR`` is set by the user, the cache lives in a directory named by a
hash of the package's kernel source files (``~/.cache/msmctl/numba/<hash>``): any change
to a kernel gets a fresh cache, and processes of the same version share one (numba's cache
writes are safe across concurrent processes).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def _source_hash() -> str:
    """Hash of the package's kernel sources: the files that define jitted functions."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"@njit" in text:  # only kernel modules can leave a stale compiled loop behind
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "msmctl", "numba", _source_hash())


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _cache_dir()
    if "numba" in sys.modules:  # imported before us: make it re-read the environment
        from numba.core import config as _config

        _config.reload_config()

import numba  # noqa: E402

JIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options (``@njit`` or ``@njit(...)``)."""
    opts = {**JIT_OPTIONS, **kwargs}
    if args and callable(args[0]):
        return numba.njit(**opts)(args[0])
    return numba.njit(*args, **opts)
