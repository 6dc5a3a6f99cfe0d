"""msmctl: experiment runner for hysteresis modelling, identification and position
control of Magnetic Shape Memory (MSM) actuators.

Light on purpose: importing :mod:`msmctl` pulls in no numba, h5py or matplotlib, so the
CLI starts instantly. The Python API is loaded on first use (see :mod:`msmctl.api`):

- :func:`run_spec` runs a spec (a file or a dict) and returns the run records;
- :func:`load_spec` loads and checks a spec into its runs;
- :func:`read_run` reads a run file (signals, units, metrics, config, model, provenance,
  ``to_xarray()``).
"""

from __future__ import annotations

from typing import Any

from msmctl._version import __version__

#: the names the package provides lazily, from :mod:`msmctl.api`
_API = ("load_spec", "read_run", "run_spec")

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    """Import :mod:`msmctl.api` on first use of one of its names."""
    if name not in _API:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from msmctl import _numba

    # before any kernel module is imported: kernels decorated later cache to disk
    _numba.enable_cache()
    from msmctl import api

    value = getattr(api, name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
