"""The entry point of a Dask task: switch numba's disk cache on *before* the kernels are
imported (their cache setting is fixed when they are decorated), then run the chunk.

This module imports only :mod:`msmctl._numba` at module level, on purpose: a Dask worker
unpickles the task function by importing its module, and everything msmctl runs is
imported only after :func:`~msmctl._numba.enable_cache`. Local pool workers inherit the
parent's choice through the environment and call :func:`msmctl.runner.pool.run_task`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from msmctl._numba import enable_cache


def run_chunk(chunk: list[Any], out_dir: str, force: bool = False) -> list[Any]:
    """Run and store every run of ``chunk`` (a list of RunConfig) in ``out_dir``
    (``force``: even those already stored there)."""
    enable_cache()
    # only now, after enable_cache (see the module docstring)
    from msmctl.runner.execute import execute

    # the client holds the lock
    return execute("", out=Path(out_dir), runs=chunk, lock=False, force=force).runs
