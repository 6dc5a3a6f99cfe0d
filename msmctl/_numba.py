"""The one place where numba options live.

``cache=True`` so a second process compiles nothing; no ``fastmath``: relay switching at
thresholds must not depend on reordered arithmetic; ``nogil`` so kernels can run in threads.
"""

from __future__ import annotations

import numba

JIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options (``@njit`` or ``@njit(...)``)."""
    opts = {**JIT_OPTIONS, **kwargs}
    if args and callable(args[0]):
        return numba.njit(**opts)(args[0])
    return numba.njit(*args, **opts)
