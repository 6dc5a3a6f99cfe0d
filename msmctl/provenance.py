"""Provenance of a run: msmctl's own commit, the command line, and the platform (CPU, BLAS,
library versions) that a bit-for-bit rerun must match. :mod:`msmctl.store` writes these as
a run file's root attributes."""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
from functools import lru_cache

from msmctl import resources
from msmctl._version import __version__


@lru_cache(maxsize=1)
def git_commit() -> tuple[str, bool | None]:
    """``(sha, dirty)`` of msmctl's own checkout; ``("unknown", None)`` without git.

    Asks git about :func:`msmctl.resources.checkout_root` only: an installed msmctl whose
    site-packages happens to sit inside some other repository must not record that
    repository's commit. Outside its checkout: ``("none (installed package)", None)``.
    """
    root = resources.checkout_root()
    if root is None:
        return NO_CHECKOUT, None
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown", None
    return (sha or "unknown"), bool(status.strip())


#: the ``git_commit`` attribute of a run written by an installed msmctl (not a checkout)
NO_CHECKOUT = "none (installed package)"


def command_line() -> str:
    """The command line of this process, shell-quoted (``shlex.join(sys.argv)``)."""
    return shlex.join(getattr(sys, "argv", None) or [])


@lru_cache(maxsize=1)
def platform_attrs() -> dict[str, str]:
    """What a run's last bits depend on beside the versions: the CPU (its name, and the one
    numba compiles for) and the BLAS build with the kernels it chose for that CPU."""
    name = platform.processor() or platform.machine() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import llvmlite.binding as llvm

        name = f"{name} (compiled for {llvm.get_host_cpu_name()})"
    except Exception:  # pragma: no cover - llvmlite comes with numba
        pass
    blas = "unknown"
    try:
        from threadpoolctl import threadpool_info

        libs = [i for i in threadpool_info() if i.get("user_api") == "blas"]
        if libs:
            blas = ", ".join(
                " ".join(
                    str(i.get(k)) for k in ("internal_api", "version", "architecture") if i.get(k)
                )
                for i in libs
            )
    except Exception:  # pragma: no cover - threadpoolctl is a dependency
        pass
    return {"cpu": name, "blas": blas}


@lru_cache(maxsize=1)
def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {
        "msmctl_version": __version__,
        "python_version": platform.python_version(),
        **platform_attrs(),
    }
    for dist, key in (
        ("numpy", "numpy"),
        ("numba", "numba"),
        ("scipy", "scipy"),
        ("control", "control"),
        ("h5py", "h5py"),
    ):
        try:
            out[f"{key}_version"] = md.version(dist)
        except md.PackageNotFoundError:
            out[f"{key}_version"] = "unknown"
    return out
