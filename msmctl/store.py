"""The one HDF5 reader and writer of run files.

Layout of a run file (``results/<name>/<label>-<hash8>.h5``)::

    /                      attributes: msmctl_version, schema_version, created (ISO 8601, UTC),
                           git_commit (sha, "+dirty" appended if the tree had changes;
                           "unknown" if git could not tell; "none (installed package)" when
                           msmctl does not run from its own checkout: msmctl_version then
                           identifies the code alone), git_dirty (true | false | "unknown"),
                           command_line (the command that wrote the file, shell-quoted
                           ``sys.argv``), overrides (JSON list of the run's ``--set``
                           strings, e.g. ``["sim.fs=4000"]``; they are already part of
                           /config), hostname, seed, status
                           (completed | diverged | failed | interrupted), message, kind,
                           name, config_hash (sha256 of the resolved spec), params (JSON of
                           the grid point), python_version, numpy_version, numba_version,
                           scipy_version, control_version, h5py_version, cpu (its
                           name and the CPU numba compiles for), blas (the BLAS library,
                           its version and the kernels it chose for the CPU)
    /config                scalar UTF-8 string dataset: the fully resolved spec as YAML
    /signals/<name>        1-D float64 datasets, attribute ``units`` (at least t, u, y);
                           ``t`` (s) is an HDF5 dimension scale attached to dimension 0 of
                           every signal of its length, so netCDF readers
                           (``xarray.open_dataset(path, group="signals",
                           engine="h5netcdf")``) show ``t`` as the coordinate
    /metrics               attributes only: one per metric (float or string)
    /model                 datasets and attributes of the model's ``to_arrays()``, plus the
                           attribute ``class`` (e.g. "Preisach"); absent if no model

Files are written to a hidden temporary name in the target directory and moved into place
with ``os.replace``, so a crash never leaves a half-written run file.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import msmctl.blocks.hysteresis as hyst
from msmctl.errors import EnvironmentProblem, SpecError
from msmctl.provenance import command_line, git_commit, versions

STATUSES = ("completed", "diverged", "failed", "interrupted")
#: root attributes that time a run (s): the kernel calls alone, loading or compiling the
#: kernel, and the whole run (its checks, the experiment and the file's writing)
TIMING_ATTRS = ("kernel_s", "load_s", "wall_s")


@dataclass
class RunResult:
    """What an experiment returns.

    Attributes
    ----------
    signals : dict
        name -> (1-D array, units), e.g. ``{"t": (t, "s"), "u": (u, "A"), "y": (y, "m")}``.
    metrics : dict
        name -> float or str.
    model : HysteresisModel or None
        The model to store in the ``model`` group.
    status : str
        completed | diverged | failed | interrupted.
    message : str
        Why a run did not complete (e.g. "non-finite output at t = 1.2345 s").
    after_store : callable, optional
        Called once the run file is written (a hardware run: the target may now forget
        its log); not stored.
    timing : dict
        Seconds the run took, as root attributes of its file (:data:`TIMING_ATTRS`): a
        simulation's ``kernel_s`` (the kernel calls alone) and ``load_s`` (loading or
        compiling the kernel); :func:`write_run` adds ``wall_s``. Not metrics: they time
        the machine, not the run.
    """

    signals: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    metrics: dict[str, float | str] = field(default_factory=dict)
    model: Any = None
    status: str = "completed"
    message: str = ""
    after_store: Any = field(default=None, compare=False, repr=False)
    timing: dict[str, float] = field(default_factory=dict, compare=False)


@dataclass
class RunRecord:
    """A run file read back (:func:`read_run`); what :func:`msmctl.read_run` and
    :func:`msmctl.run_spec` return.

    Attributes
    ----------
    path : pathlib.Path
        The run file.
    attrs : dict
        The root attributes: provenance, status, seed, config hash (see the module
        docstring).
    config : dict
        The fully resolved spec as plain data.
    config_text : str
        The same spec as the stored YAML text.
    signals : dict
        name -> 1-D float64 array in SI units (``t`` in s).
    units : dict
        name -> units of each signal, e.g. ``{"t": "s", "u": "A", "y": "m"}``.
    metrics : dict
        name -> float or str.
    model : HysteresisModel or None
        The stored model (None if there is none or it was not loaded).
    model_arrays : tuple or None
        ``(datasets, attrs)`` of the model group, to rebuild the model later.
    """

    path: Path
    attrs: dict[str, Any]
    config: dict[str, Any]
    config_text: str
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    metrics: dict[str, Any]
    model: Any = None
    model_arrays: tuple[dict[str, np.ndarray], dict[str, Any]] | None = None

    @property
    def status(self) -> str:
        """The run's status attribute."""
        return str(self.attrs.get("status"))

    @property
    def params(self) -> dict[str, Any]:
        """The grid point's values."""
        return json.loads(self.attrs.get("params", "{}"))

    @property
    def overrides(self) -> list[str]:
        """The run's ``--set`` strings (empty for files written before they were kept)."""
        return json.loads(self.attrs.get("overrides", "[]"))

    def to_xarray(self) -> Any:
        """The run as an ``xarray.Dataset``.

        ``t`` is the coordinate; every other signal of its length is a data variable along
        ``t`` (a signal of another length gets its own dimension ``<name>_index``); each
        variable carries its ``units`` attribute. The dataset's attributes are the root
        attributes (provenance), ``config`` (the YAML text) and the metrics (a metric
        whose name is taken by a root attribute is stored as ``metric_<name>``). Booleans
        and None become strings, so that ``Dataset.to_netcdf`` accepts every attribute.

        Returns
        -------
        xarray.Dataset
        """
        import xarray as xr

        t = self.signals.get("t")
        coords = {} if t is None else {"t": ("t", t, {"units": self.units.get("t", "s")})}
        data_vars = {}
        for key, values in self.signals.items():
            if key == "t":
                continue
            dim = "t" if t is not None and values.shape == t.shape else f"{key}_index"
            data_vars[key] = (dim, values, {"units": self.units.get(key, "")})
        attrs = {k: _netcdf_attr(v) for k, v in self.attrs.items()}
        attrs["config"] = self.config_text
        for key, value in self.metrics.items():
            attrs[f"metric_{key}" if key in attrs else key] = _netcdf_attr(value)
        return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def _netcdf_attr(value: Any) -> Any:
    # netCDF attributes are numbers or strings: no bool, no None
    if value is None or isinstance(value, bool | np.bool_):
        return str(value).lower()
    return value


def _attr_value(value: Any) -> Any:
    if value is None:
        return "none"
    if isinstance(value, bool | int | float | str | np.generic):
        return value
    return json.dumps(value, default=str)


def _set_attrs(obj: Any, values: dict[str, Any]) -> None:
    """Write new attributes on an h5py object, as ``obj.attrs[key] = value`` writes them.

    Scalars and strings go through h5py's low-level API in one call each (the high-level
    setter writes each under a temporary name, then renames it: twice the HDF5 calls, and
    a run file has dozens of attributes); anything else, or a name already present, takes
    the high-level setter.
    """
    import h5py

    scalar = h5py.h5s.create(h5py.h5s.SCALAR)
    for key, value in values.items():
        if isinstance(value, str):
            arr = np.array(value, dtype=h5py.string_dtype("utf-8"))
        elif isinstance(value, bool | int | float | np.bool_ | np.integer | np.floating):
            arr = np.asarray(value)
        else:
            obj.attrs[key] = value
            continue
        name = key.encode("utf-8")
        if h5py.h5a.exists(obj.id, name):
            obj.attrs[key] = value
            continue
        h5py.h5a.create(obj.id, name, h5py.h5t.py_create(arr.dtype, logical=True), scalar).write(
            arr
        )


def write_run(
    path: str | os.PathLike,
    result: RunResult,
    *,
    config_text: str,
    config_hash: str,
    seed: int,
    schema_version: int,
    kind: str = "",
    name: str = "",
    params: dict[str, Any] | None = None,
    overrides: Sequence[str] = (),
    command: str | None = None,
    backend: str = "sim",
    started: float | None = None,
    check_s: float = 0.0,
) -> Path:
    """Write one run file atomically (temporary name, then ``os.replace``).

    Parameters
    ----------
    path : str or os.PathLike
        Destination; its directory is created if needed.
    result : RunResult
        Signals, metrics, model and status.
    config_text : str
        The fully resolved spec as YAML.
    config_hash : str
        sha256 of the resolved spec (``msmctl.spec.config_hash``).
    seed, schema_version, kind, name, params
        Stored as root attributes (``params`` as JSON).
    overrides : sequence of str
        The run's ``--set`` strings, stored as the JSON list ``overrides``.
    command : str, optional
        The ``command_line`` attribute; default :func:`command_line` (at write time).
    backend : str
        Where the run ran (``sim``, ``udp``): the ``backend`` attribute. A hardware run is
        another result of the same config, so resume looks for the same backend.
    started : float, optional
        ``time.perf_counter()`` when the run began: the ``wall_s`` attribute is
        ``check_s`` plus the time from then to the end of the file's writing.
    check_s : float
        Seconds the run's checks took before it began.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import h5py

    if result.status not in STATUSES:
        raise ValueError(f"status: expected one of {STATUSES}, got {result.status!r}")
    path = Path(path)
    sha, dirty = git_commit()
    # Ctrl-C waits for the write: a run file is whole or absent, and the interrupt is
    # not swallowed by h5py's clean-up
    with deferred_sigint(), atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            root = dict(versions())
            root.update(
                schema_version=schema_version,
                created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                git_commit=sha + ("+dirty" if dirty else ""),
                git_dirty="unknown" if dirty is None else bool(dirty),
                command_line=command_line() if command is None else command,
                overrides=json.dumps(list(overrides)),
                hostname=socket.gethostname(),
                seed=seed,
                status=result.status,
                message=result.message,
                kind=kind,
                name=name,
                config_hash=config_hash,
                backend=backend,
                params=json.dumps(params or {}, default=str, sort_keys=True),
            )
            root.update((k, float(v)) for k, v in result.timing.items())
            _set_attrs(f, root)
            f.create_dataset("config", data=config_text, dtype=h5py.string_dtype("utf-8"))
            _write_signals(f, result.signals)
            met = f.create_group("metrics")
            _set_attrs(met, {key: _attr_value(value) for key, value in result.metrics.items()})
            if result.model is not None:
                _write_model(f, result.model)
            if started is not None:  # last, so that it covers the writing
                _set_attrs(f, {"wall_s": float(check_s + time.perf_counter() - started)})
    return path


def _write_signals(f: Any, signals: dict[str, tuple[np.ndarray, str]]) -> None:
    """The ``/signals`` group: one float64 dataset per signal with its ``units``, ``t``
    attached as their dimension scale."""
    sig = f.create_group("signals")
    for key, (values, units) in signals.items():
        ds = sig.create_dataset(key, data=np.asarray(values, dtype=np.float64))
        _set_attrs(ds, {"units": units})
    _attach_time_scale(sig)


def _write_model(f: Any, model: Any) -> None:
    """The ``/model`` group: the model's ``to_arrays()`` datasets and attributes, and its
    ``class``."""
    datasets, attrs = model.to_arrays()
    grp = f.create_group("model")
    _set_attrs(
        grp,
        {
            "class": type(model).__name__,
            **{key: _attr_value(value) for key, value in attrs.items()},
        },
    )
    for key, value in datasets.items():
        grp.create_dataset(key, data=np.asarray(value))


def _attach_time_scale(sig: Any) -> None:
    """Make ``t`` a dimension scale of every signal of its length (the values stay as
    they are: only attributes are added), so netCDF readers see ``t`` as the
    coordinate."""
    if "t" not in sig:
        return
    t = sig["t"]
    t.make_scale("t")
    for key, ds in sig.items():
        if key != "t" and ds.shape == t.shape:
            ds.dims[0].attach_scale(t)


def _plain(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def model_class(name: str) -> type:
    """The hysteresis model class stored under ``name`` in a run file's ``model`` group."""

    cls = getattr(hyst, name, None)
    if not isinstance(cls, type):
        raise ValueError(f"model.class: unknown hysteresis model class {name!r}")
    return cls


def read_model_arrays(f: Any) -> tuple[str, dict[str, np.ndarray], dict[str, Any]] | None:
    """``(class name, datasets, attrs)`` of an open file's ``model`` group, or None."""
    if "model" not in f:
        return None
    grp = f["model"]
    attrs = {k: _plain(v) for k, v in grp.attrs.items()}
    cls = str(attrs.pop("class", ""))
    return cls, {k: grp[k][()] for k in grp}, attrs


def read_model(path: str | os.PathLike) -> Any:
    """Rebuild the hysteresis model stored in a run file (``model: {from: path}``)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            found = read_model_arrays(f)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the run file ({exc})") from None
    if found is None:
        raise ValueError(f"{path}: the run file has no model group")
    cls, datasets, attrs = found
    return model_class(cls).from_arrays(datasets, attrs)


def read_run_header(
    path: str | os.PathLike,
) -> tuple[dict[str, Any], str, dict[str, str], dict[str, Any], Any]:
    """A run file without its signals' values (what a report's tables need):
    ``(attrs, config text, signal units, metrics, model)``, the model as ``(class,
    datasets, attrs)`` or None.

    Raises
    ------
    ValueError
        If the file cannot be read or is not a run file.
    """
    return _read(Path(path), signals=False)[:5]


def _read(path: Path, signals: bool) -> tuple:
    """The one reading of a run file: attributes, config text, units, metrics, the model's
    arrays and, with ``signals``, the signals' values."""
    import h5py

    try:
        with deferred_sigint(), h5py.File(path, "r") as f:
            attrs = {k: _plain(v) for k, v in f.attrs.items()}
            if "config" not in f or "signals" not in f:
                raise ValueError(f"{path}: not an msmctl run file (no config or signals)")
            config_text = str(_plain(f["config"][()]))
            values = {k: ds[()] for k, ds in f["signals"].items()} if signals else None
            units = {k: str(_plain(ds.attrs.get("units", ""))) for k, ds in f["signals"].items()}
            metrics = (
                {k: _plain(v) for k, v in f["metrics"].attrs.items()} if "metrics" in f else {}
            )
            found = read_model_arrays(f)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the run file ({exc})") from None
    return attrs, config_text, units, metrics, found, values


def read_run(path: str | os.PathLike, *, load_model: bool = True) -> RunRecord:
    """Read a run file: attributes, config, signals, metrics and model.

    Parameters
    ----------
    path : str or os.PathLike
        The run file.
    load_model : bool
        Rebuild the stored model (else ``model`` is None; ``model_arrays`` is kept).

    Returns
    -------
    RunRecord

    Raises
    ------
    ValueError
        If the file cannot be read or is not a run file.
    """
    import yaml

    path = Path(path)
    attrs, config_text, units, metrics, found, signals = _read(path, signals=True)
    try:
        config = yaml.safe_load(config_text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: the stored config is not YAML ({exc})") from None
    model = None
    arrays = None
    if found is not None:
        cls, datasets, mattrs = found
        arrays = (datasets, mattrs)
        if load_model:
            model = model_class(cls).from_arrays(datasets, mattrs)
    return RunRecord(
        path=path,
        attrs=attrs,
        config=config if isinstance(config, dict) else {},
        config_text=config_text,
        signals=signals,
        units=units,
        metrics=metrics,
        model=model,
        model_arrays=arrays,
    )


#: run statuses that are results and are never recomputed
CACHED_STATUSES = ("completed", "diverged")


#: a temporary run file untouched this long (s) is left over from a killed process
STALE_TEMP_S = 60.0


def run_index(out_dir: str | os.PathLike) -> dict[str, list[Path]]:
    """The run files of ``out_dir`` by the 8-character hash in their names, read once (a
    grid of thousands of runs looks each up in this, not in a glob per run)."""
    index: dict[str, list[Path]] = {}
    directory = Path(out_dir)
    if not directory.is_dir():
        return index
    for path in sorted(directory.glob("*.h5")):
        stem = path.stem
        if not path.name.startswith(".") and len(stem) > 9 and stem[-9] == "-":
            index.setdefault(stem[-8:], []).append(path)
    return index


def find_run(
    config_hash: str,
    out_dir: str | os.PathLike,
    index: dict[str, list[Path]] | None = None,
    backend: str = "sim",
) -> Path | None:
    """The run file in ``out_dir`` that already holds the result of the run with this
    config hash on this backend, if any (resume).

    Any ``*-<hash8>.h5`` file (the label part may differ: the same config reached through
    another grid) whose ``config_hash`` attribute equals ``config_hash`` in full, whose
    ``backend`` attribute is ``backend`` (files written before it existed: ``sim``) and
    whose status is ``completed`` or ``diverged``. Unreadable files are ignored (they are
    re-run and replaced). ``index`` (:func:`run_index` of ``out_dir``) saves the scan.
    """
    import h5py

    if index is None:
        index = run_index(out_dir)
    for path in index.get(config_hash[:8], ()):
        try:
            with deferred_sigint(), h5py.File(path, "r") as f:
                attrs = f.attrs
                if (
                    str(_plain(attrs.get("config_hash", ""))) == config_hash
                    and str(_plain(attrs.get("backend", "sim"))) == backend
                    and str(_plain(attrs.get("status", ""))) in CACHED_STATUSES
                    and "signals" in f
                ):
                    return path
        except OSError:
            continue
    return None


def _host_tag() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname())[:32] or "host"


def temporary_path(path: Path) -> Path:
    """The hidden temporary name a file is written under before it is renamed into place:
    ``.<name>.<host>-<pid>.tmp`` (:func:`remove_stale_temporaries` reads the owner back)."""
    return path.with_name(f".{path.name}.{_host_tag()}-{os.getpid()}.tmp")


_TEMP = re.compile(r"^\..+\.(?P<host>[A-Za-z0-9_-]+)-(?P<pid>\d+)\.tmp$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    # a zombie answers signal 0 but writes nothing more (an orphan whose init does not
    # reap it stays one: seen here after kill -9 of a sweep)
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rpartition(b")")[2].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def remove_stale_temporaries(out_dir: str | os.PathLike, age_s: float = STALE_TEMP_S) -> list[Path]:
    """Delete the temporaries (see :func:`temporary_path`) that dead processes left in
    ``out_dir``: this host's whose process is gone (kill -9, power loss), other hosts' (a
    shared file system) untouched for an hour, and names without an owner untouched for
    ``age_s``. A live writer's file is never touched.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    import time

    now = time.time()
    removed: list[Path] = []
    directory = Path(out_dir)
    if not directory.is_dir():
        return removed
    host = _host_tag()
    for path in sorted(directory.glob(".*.tmp")):
        try:
            m = _TEMP.match(path.name)
            age = now - path.stat().st_mtime
            if m is None:
                stale = age > age_s
            elif m["host"] == host:
                pid = int(m["pid"])
                stale = pid != os.getpid() and not _pid_alive(pid)
            else:
                stale = age > 3600.0
            if stale:
                path.unlink()
                removed.append(path)
        except (OSError, ValueError):
            continue
    return removed


@contextmanager
def deferred_sigint():
    """Hold Ctrl-C (SIGINT) back while the block runs, then deliver it.

    Around HDF5 I/O: a KeyboardInterrupt raised inside h5py can be swallowed by its
    clean-up code ("Exception ignored in ... WeakValueDictionary") or cut a write short;
    held back, the I/O finishes and the interrupt arrives right after it. The Python-level
    handler is swapped (a signal mask would not do: the signal may land in another thread,
    and Python still raises in the main one). Only the main thread handles signals;
    elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)  # the default handler raises KeyboardInterrupt
            elif previous == signal.SIG_DFL:
                raise KeyboardInterrupt


def prepare_output_dir(path: str | os.PathLike, key: str = "--out") -> Path:
    """Create the output directory and check that files can be written into it, before
    any run starts; remove what dead processes left there.

    Raises
    ------
    SpecError
        ``path`` exists and is not a directory (a mistake in the command line).
    EnvironmentProblem
        The directory cannot be created or written (permissions, a read-only or full
        file system, ``/proc``).
    """
    import tempfile

    directory = Path(path)
    if directory.exists() and not directory.is_dir():
        raise SpecError(
            f"{directory} exists and is not a directory; expected a directory for the output files",
            key=key,
        )
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".msmctl-probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise EnvironmentProblem(f"{directory}: cannot write there ({reason})") from None
    remove_stale_temporaries(directory)
    return directory


class OutputLock:
    """An exclusive lock on an output directory (``.msmctl.lock``, ``flock``), so two runs or
    sweeps into one directory never compute the same run twice: the second waits, then
    finds the first one's results cached.

    Parameters
    ----------
    directory : path-like
        The output directory (created beforehand).
    on_wait : callable, optional
        Called once with a message when another process holds the lock.
    """

    def __init__(self, directory: str | os.PathLike, on_wait=None) -> None:
        self.path = Path(directory) / ".msmctl.lock"
        self.on_wait = on_wait
        self._fh = None

    def __enter__(self) -> OutputLock:
        import fcntl

        try:
            self._fh = self.path.open("a+")
        except OSError as exc:
            raise EnvironmentProblem(
                f"{self.path}: cannot create the lock file ({exc.strerror or exc})"
            ) from None
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._fh.seek(0)
            owner = self._fh.read().strip() or "another msmctl"
            if self.on_wait is not None:
                self.on_wait(f"waiting for {owner} to finish with {self.path.parent}")
            fcntl.flock(self._fh, fcntl.LOCK_EX)
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(f"msmctl pid {os.getpid()} on {socket.gethostname()}\n")
        self._fh.flush()
        return self

    def __exit__(self, *exc) -> None:
        import fcntl

        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


#: set by a sweep worker: a check that its parent is alive, asked right before a finished
#: file is renamed into place, so nothing lands after the parent's end
WRITE_ALLOWED = None


@contextmanager
def atomic_path(path: str | os.PathLike):
    """Write a file atomically: yields a temporary path in the same directory; when the
    block ends without an exception the temporary is renamed to ``path``, else removed.

    The one place where msmctl writes files: run files, tables, figures, JSON.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        yield tmp
        if WRITE_ALLOWED is not None and not WRITE_ALLOWED():
            raise OSError(f"{path}: not written: the process that asked for it has ended")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 text to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
