"""Measurements recorded elsewhere (``measurement: {from: FILE}``) and lost hardware samples.

:func:`read_recorded` reads time (s), coil current (A) and position (m) from

* an msmctl run file (HDF5 written by :mod:`msmctl.store`) of a ``hysteresis`` or
  ``identification`` run, on either backend: the columns name its signals;
* any other HDF5 file: the columns name datasets (paths such as ``log/t`` work);
* a CSV text file: a header row names the columns (``,``, ``;``, tab or blanks between
  fields; lines starting with ``#`` and blank lines are skipped);
* a MATLAB MAT-file, v5/v7 or v7.3: plain vectors, Simulink's "Structure with time" and
  "Array" layouts and dSPACE ControlDesk recordings (:mod:`msmctl.kinds.matfile`).

and checks what the identification relies on: the three columns exist, are numeric and
finite and equally long, time is strictly increasing and uniform (every step within
:data:`STEP_TOLERANCE` of the mean step), and the rate matches ``sim.fs`` within
:data:`RATE_TOLERANCE`. msmctl does not resample: interpolating a measurement onto another
grid would change the very dynamics, delay and noise that the identification's path models,
so a file at another rate is refused with the rate to put in ``sim.fs``. Every problem is a
one-line :class:`msmctl.errors.SpecError` naming the data file, the column and the spec key.

Readings lost on the wire (NaN in a ``udp`` run's ``y``) are filled by :func:`fill_lost`:
gaps of at most :data:`MAX_GAP_S` are interpolated linearly and counted, longer gaps or more
than :data:`MAX_LOST_FRACTION` of the samples lost refuse the data.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msmctl.errors import SpecError
from msmctl.kinds.matfile import MAT_HEADER_BYTES, mat_version, read_mat_signals
from msmctl.kinds.matfile import LogError as _Bad
from msmctl.store import read_run

#: the first bytes of every HDF5 file
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
#: relative difference allowed between the file's rate and ``sim.fs``
RATE_TOLERANCE = 1e-3
#: relative deviation of any time step from the mean step that still counts as uniform
#: (loggers print time stamps with few digits)
STEP_TOLERANCE = 0.01
#: longest gap of lost readings (s) filled by linear interpolation
MAX_GAP_S = 0.005
#: largest fraction of lost readings a record may have
MAX_LOST_FRACTION = 0.01
#: run kinds whose signals are an open-loop measurement of the actuator
RUN_KINDS = ("hysteresis", "identification")
#: units each column must have where the file states them
UNITS = {"t": "s", "u": "A", "y": "m", "r": "m", "u_ff": "A", "u_fb": "A"}
#: bytes a log may hold per sample of the run it records (room for 256 float64 signals),
#: and at least :data:`MIN_LOG_BYTES`: a larger file (or one whose header claims more) is
#: refused before it is read
LOG_BYTES_PER_SAMPLE = 256 * 8
MIN_LOG_BYTES = 256 * 2**20


def log_budget(n_samples: int | None) -> int:
    """Bytes a log of a run of ``n_samples`` samples may hold (see
    :data:`LOG_BYTES_PER_SAMPLE`)."""
    return max(MIN_LOG_BYTES, LOG_BYTES_PER_SAMPLE * int(n_samples or 0))


@dataclass
class Recorded:
    """A measurement read from a file, on a uniform grid at the spec's ``sim.fs``.

    Attributes
    ----------
    t : numpy.ndarray
        Time (s) as stored in the file.
    u : numpy.ndarray
        Coil current (A).
    y : numpy.ndarray
        Position (m), lost readings filled (see :func:`fill_lost`).
    source : str
        What the file was: ``csv``, ``hdf5`` or ``run:<kind>``.
    lost : int
        Readings that were lost and filled by interpolation.
    rate_hz : float
        The file's sampling rate, ``(n - 1) / (t[-1] - t[0])``.
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    source: str
    lost: int = 0
    rate_hz: float = float("nan")


@dataclass
class Log:
    """A recorded run's signals, read and checked by :func:`read_log`.

    Attributes
    ----------
    signals : dict
        Column (``t``, ``u``, ``y``, ``r``, ...) -> float64 array, all of one length.
    source : str
        What the file was: ``csv``, ``hdf5``, ``mat``, ``mat-v7.3`` or ``run:<kind>``.
    lost : int
        Position readings lost and filled by interpolation.
    rate_hz : float
        The file's sampling rate.
    """

    signals: dict[str, np.ndarray]
    source: str
    lost: int = 0
    rate_hz: float = float("nan")


def read_log(
    path: str,
    columns: dict[str, str],
    fs: float,
    *,
    key: str,
    shown: str | None = None,
    max_samples: int | None = None,
    run_kinds: tuple[str, ...] = RUN_KINDS,
) -> Log:
    """Read and check a recorded run's signals: :func:`read_recorded` for any columns.

    Parameters
    ----------
    path : str
        The data file.
    columns : dict
        Column -> the file's name for it; must hold ``t`` (s) and ``y`` (m, where lost
        readings are filled); units as :data:`UNITS` where the file states them.
    fs : float
        The spec's ``sim.fs`` (Hz).
    key : str
        The spec block naming the file, for messages.
    shown : str, optional
        How messages name the spec file.
    max_samples : int, optional
        Keep only the first ``max_samples`` samples; also sets the file's byte budget
        (:func:`log_budget`).
    run_kinds : tuple of str
        The msmctl run kinds whose run files are accepted.

    Returns
    -------
    Log

    Raises
    ------
    SpecError
        One line naming the data file, the spec key (``key.column``) and what is wrong.
    """
    name = Path(path).name
    try:
        sig, source, lost_ok = _read_columns(
            Path(path), columns, run_kinds, log_budget(max_samples)
        )
        lost = 0
        if lost_ok:
            sig["y"], lost, gap = fill_lost(sig["y"])
            _check_lost(sig["y"].size, lost, gap, fs)
        _check_finite(sig, columns)
        rate = _check_time(sig["t"], fs)
    except _Bad as bad:
        where = f"{key}.{bad.column}" if bad.column else f"{key}.from"
        raise SpecError(f"{name}: {bad.message}", file=shown or str(path), key=where) from None
    if max_samples is not None and sig["t"].size > max_samples:
        sig = {c: v[:max_samples] for c, v in sig.items()}
    return Log(signals=sig, source=source, lost=lost, rate_hz=rate)


def read_recorded(
    path: str,
    columns: dict[str, str],
    fs: float,
    *,
    key: str,
    shown: str | None = None,
    max_samples: int | None = None,
) -> Recorded:
    """Read and check a recorded measurement.

    Parameters
    ----------
    path : str
        The data file (absolute: composition resolved it).
    columns : dict
        ``{"t": name, "u": name, "y": name}``: the file's column (or signal, dataset) names.
    fs : float
        The spec's ``sim.fs`` (Hz), which the file's rate must match.
    key : str
        The spec block naming the file and its columns (``measurement`` or
        ``validation``), for messages.
    shown : str, optional
        How messages name the spec file (default: the data file).
    max_samples : int, optional
        Keep only the first ``max_samples`` samples (the spec's ``sim.duration``).

    Returns
    -------
    Recorded

    Raises
    ------
    SpecError
        One line naming the data file, the spec key and what is wrong.
    """
    cols = {"t": columns["t"], "u": columns["u"], "y": columns["y"]}
    log = read_log(path, cols, fs, key=key, shown=shown, max_samples=max_samples)
    s = log.signals
    return Recorded(
        t=s["t"], u=s["u"], y=s["y"], source=log.source, lost=log.lost, rate_hz=log.rate_hz
    )


def _read_columns(
    path: Path,
    columns: dict[str, str],
    run_kinds: tuple[str, ...] = RUN_KINDS,
    budget: int = MIN_LOG_BYTES,
):
    """``(signals, source, lost_ok)`` of a file of any of the four kinds."""
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(MAT_HEADER_BYTES)
    except OSError as exc:
        raise _Bad(f"cannot read the file ({exc.strerror or exc})") from None
    if size > budget:  # checked before anything is read
        raise _Bad(
            f"the file is {size} bytes, beyond what a log of this run can need "
            f"({budget} bytes); cut it to the run, or lengthen sim.duration"
        )
    version = mat_version(head)
    if version is not None:
        sig, source = read_mat_signals(path, columns, budget, UNITS)
        return _same_length(sig, columns), source, False
    if head[: len(HDF5_MAGIC)] == HDF5_MAGIC:
        return _read_hdf5(path, columns, run_kinds, budget)
    return _read_csv(path, columns), "csv", False


def _read_hdf5(
    path: Path,
    columns: dict[str, str],
    run_kinds: tuple[str, ...] = RUN_KINDS,
    budget: int = MIN_LOG_BYTES,
):
    """An msmctl run file (its signals) or any HDF5 file (its datasets)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            is_run = "config" in f and "signals" in f
    except OSError as exc:
        raise _Bad(f"cannot read the HDF5 file ({exc})") from None
    if is_run:
        return _read_run_file(path, columns, run_kinds)
    out = {}
    try:
        with h5py.File(path, "r") as f:
            names = _dataset_names(f)
            for col in columns:
                ds = f.get(columns[col])
                if not isinstance(ds, h5py.Dataset):
                    raise _Bad(
                        f"no dataset {columns[col]!r} for {_WHAT[col]} (the file has: "
                        f"{_listing(names)})",
                        col,
                    )
                stated = ds.attrs.get("units")
                if isinstance(stated, bytes):
                    stated = stated.decode("utf-8", "replace")
                if stated is not None and str(stated) != UNITS[col]:
                    raise _Bad(
                        f"dataset {columns[col]!r} is in {stated!r}, expected {UNITS[col]!r}", col
                    )
                claimed = int(ds.size) * ds.dtype.itemsize
                if claimed > budget:  # the shape is in the header: nothing read yet
                    raise _Bad(
                        f"dataset {columns[col]!r} claims shape {ds.shape} "
                        f"({claimed} bytes), beyond what a log of this run can need",
                        col,
                    )
                out[col] = _vector(ds[()], columns[col], col)
    except OSError as exc:
        raise _Bad(f"cannot read the HDF5 file ({exc})") from None
    return _same_length(out, columns), "hdf5", False


def _read_run_file(path: Path, columns: dict[str, str], run_kinds: tuple[str, ...] = RUN_KINDS):
    """The signals of an msmctl hysteresis or identification run (either backend)."""
    try:
        rec = read_run(path, load_model=False)
    except ValueError as exc:
        raise _Bad(str(exc).removeprefix(f"{path}: ")) from None
    kind = str(rec.attrs.get("kind", ""))
    if kind not in run_kinds:
        expected = (
            "a hysteresis or identification run (an open-loop measurement)"
            if tuple(run_kinds) == RUN_KINDS
            else f"a {' or '.join(run_kinds)} run"
        )
        raise _Bad(f"an msmctl {kind or 'unknown'!s} run; expected {expected}")
    status = str(rec.attrs.get("status", ""))
    if status != "completed":
        raise _Bad(f"the run's status is {status!r}; expected a completed run")
    out = {}
    for col in columns:
        name = columns[col]
        if name not in rec.signals:
            raise _Bad(
                f"no signal {name!r} for {_WHAT[col]} (the run has: "
                f"{_listing(sorted(rec.signals))})",
                col,
            )
        units = rec.units.get(name, "")
        if units != UNITS[col]:
            raise _Bad(f"signal {name!r} is in {units!r}, expected {UNITS[col]!r}", col)
        out[col] = _vector(rec.signals[name], name, col)
    # on the udp backend NaN marks a reading lost on the wire
    hardware = any(str(k).startswith("udp_") for k in rec.metrics)
    return _same_length(out, columns), f"run:{kind}", hardware


def _read_csv(path: Path, columns: dict[str, str]):
    """Columns of a CSV text file with a header row."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise _Bad(
            "neither an HDF5 file nor a UTF-8 CSV text file (nor a MAT-file of version 5, 7 or 7.3)"
        ) from None
    except OSError as exc:
        raise _Bad(f"cannot read the file ({exc.strerror or exc})") from None
    lines = [
        (i + 1, line)
        for i, line in enumerate(text.splitlines())
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise _Bad(
            "the file is empty; expected a header row naming the columns "
            f"({', '.join(columns.values())}) and data rows"
        )
    header_no, header = lines[0]
    delim = next((d for d in (",", ";", "\t") if d in header), None)
    names = _split(header, delim)
    if len(set(names)) != len(names):
        raise _Bad(f"line {header_no}: the header names a column twice ({header.strip()!r})")
    index = {}
    for col in columns:
        if columns[col] not in names:
            raise _Bad(
                f"no column {columns[col]!r} for {_WHAT[col]} (the header has: {_listing(names)})",
                col,
            )
        index[col] = names.index(columns[col])
    if len(lines) < 2:
        raise _Bad("no data rows after the header")
    data = np.empty((len(lines) - 1, len(columns)))
    for row, (no, line) in enumerate(lines[1:]):
        fields = _split(line, delim)
        if len(fields) != len(names):
            raise _Bad(f"line {no}: {len(fields)} fields, the header has {len(names)}")
        for j, col in enumerate(columns):
            try:
                data[row, j] = float(fields[index[col]])
            except ValueError:
                raise _Bad(f"line {no}: {fields[index[col]]!r} is not a number", col) from None
    return {col: data[:, j].copy() for j, col in enumerate(columns)}


def _split(line: str, delim: str | None) -> list[str]:
    if delim is None:
        return line.split()
    return [f.strip() for f in next(csv.reader(io.StringIO(line), delimiter=delim))]


_WHAT = {
    "t": "time (s)",
    "u": "the current (A)",
    "y": "the position (m)",
    "r": "the reference (m)",
    "u_ff": "the feedforward current (A)",
    "u_fb": "the feedback current (A)",
}


def _listing(names: list[str], limit: int = 12) -> str:
    shown = ", ".join(map(str, names[:limit]))
    more = f", ... ({len(names)} in all)" if len(names) > limit else ""
    return (shown + more) or "nothing"


def _dataset_names(f) -> list[str]:
    import h5py

    names: list[str] = []
    f.visititems(lambda n, obj: names.append(n) if isinstance(obj, h5py.Dataset) else None)
    return names


def _vector(values, name: str, col: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1 or arr.dtype.kind not in "fiu":
        raise _Bad(
            f"{name!r} is not a 1-D numeric column (shape {arr.shape}, type {arr.dtype})", col
        )
    return arr.astype(np.float64)


def _same_length(arrays: dict[str, np.ndarray], columns: dict[str, str]):
    sizes = [a.size for a in arrays.values()]
    if len(set(sizes)) != 1:
        raise _Bad(
            "columns of different lengths: "
            + ", ".join(f"{columns.get(c, c)} {a.size}" for c, a in arrays.items())
        )
    if sizes[0] == 0:
        raise _Bad("the columns are empty; expected data")
    return arrays


def _check_finite(arrays: dict[str, np.ndarray], columns: dict[str, str]) -> None:
    for col, arr in arrays.items():
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.argmax(bad))
            raise _Bad(
                f"column {columns[col]!r} has {int(bad.sum())} missing or non-finite "
                f"value(s), the first at sample {i}",
                col,
            )


def _check_time(t: np.ndarray, fs: float) -> float:
    """The file's rate (Hz), after checking that ``t`` is increasing, uniform and at fs."""
    if t.size < 2:
        raise _Bad(f"{t.size} sample; expected at least 2", "t")
    dt = np.diff(t)
    if not np.all(dt > 0):
        i = int(np.argmax(dt <= 0))
        raise _Bad(
            f"time is not strictly increasing at sample {i + 1} "
            f"(t = {t[i]:.9g} s, then {t[i + 1]:.9g} s)",
            "t",
        )
    step = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dt - step)
    if dev.max() > STEP_TOLERANCE * step:
        i = int(np.argmax(dev))
        raise _Bad(
            f"non-uniform time: the step after sample {i} is {dt[i]:.6g} s, the mean "
            f"step {step:.6g} s (expected every step within "
            f"{STEP_TOLERANCE:.0%} of it)",
            "t",
        )
    rate = 1.0 / step
    if abs(rate - fs) > RATE_TOLERANCE * fs:
        raise _Bad(
            f"sampled at {rate:.6g} Hz, sim.fs is {fs:g} Hz; set sim.fs to the file's "
            f"rate (msmctl does not resample: interpolation would change the dynamics "
            f"and noise the identification's path models)",
            "t",
        )
    return rate


def fill_lost(y: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Fill readings lost on the wire (NaN) by linear interpolation between neighbours
    (held at the ends).

    Parameters
    ----------
    y : numpy.ndarray
        Readings (m), NaN where lost.

    Returns
    -------
    y : numpy.ndarray
        The readings with every gap filled (a copy; ``y`` itself if nothing was lost).
    lost : int
        Number of lost readings.
    longest : int
        Longest run of consecutive lost readings (samples).

    Raises
    ------
    ValueError
        When no reading at all was received.
    """
    y = np.asarray(y, dtype=np.float64)
    bad = ~np.isfinite(y)
    lost = int(bad.sum())
    if lost == 0:
        return y, 0, 0
    if lost == y.size:
        raise _Bad("every reading was lost", "y")
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int((ends - starts).max())
    k = np.arange(y.size)
    out = y.copy()
    out[bad] = np.interp(k[bad], k[~bad], y[~bad])
    return out, lost, longest


def _check_lost(n: int, lost: int, longest: int, fs: float) -> None:
    if longest > max(1, int(round(MAX_GAP_S * fs))):
        raise _Bad(
            f"{longest} consecutive readings lost ({longest / fs * 1e3:.3g} ms); at "
            f"most {MAX_GAP_S * 1e3:g} ms are interpolated",
            "y",
        )
    if lost > MAX_LOST_FRACTION * n:
        raise _Bad(f"{lost} of {n} readings lost; expected at most {MAX_LOST_FRACTION:.0%}", "y")


def lost_problem(n: int, lost: int, longest: int, fs: float) -> str | None:
    """Why a hardware record with ``lost`` readings (``longest`` in a row) out of ``n`` is
    not used, or None when its gaps may be interpolated."""
    try:
        _check_lost(n, lost, longest, fs)
    except _Bad as bad:
        return bad.message
    return None
