"""Parameter sets and sim plant files of msmtarget (docs/target.md, sections 1 and 2).

A parameter set is everything the C target needs to run one closed-loop run by itself:
the blocks' coefficients and initial states as :mod:`msmctl.blocks.loop`'s kernel sees
them (the same float64 values, so the target's loop gives the same bits), the reference,
and the run's safety settings. :func:`from_controller` builds one from a
:class:`~msmctl.blocks.loop.Controller`, :func:`open_loop` one that commands a current
sequence; :func:`encode_plant` writes the plant file of ``msmtarget --io sim``.
"""

from __future__ import annotations

import hashlib
import math
import struct

import numpy as np

from msmctl.blocks.loop import KIND_LINEAR, Controller, Plant
from msmctl.blocks.lti import DiscreteLTI

SET_MAGIC = b"MSMPSET\0"
SET_VERSION = 1
SET_HEADER = 512
PLANT_MAGIC = b"MSMPLNT\0"
PLANT_VERSION = 1
PLANT_HEADER = 256

#: header fields of a set, in index order, with their struct codes (f64, u64, i64)
SET_FIELDS: tuple[tuple[str, str], ...] = (
    ("fs", "d"), ("n_samples", "Q"), ("mode", "Q"), ("u_lo", "d"), ("u_hi", "d"),
    ("f_a00", "d"), ("f_a01", "d"), ("f_a10", "d"), ("f_a11", "d"), ("f_b0", "d"),
    ("f_b1", "d"), ("f_c0", "d"), ("f_c1", "d"), ("f_d", "d"), ("fx0", "d"), ("fx1", "d"),
    ("kp", "d"), ("ki", "d"), ("integ0", "d"), ("K", "d"), ("substeps", "Q"), ("mkind", "q"),
    ("n_mpf", "Q"), ("n_mpi", "Q"), ("n_msf", "Q"), ("n_msi", "Q"), ("z0", "d"), ("y0", "d"),
    ("overrun_ignore", "Q"), ("overrun_max_total", "Q"), ("overrun_max_row", "Q"),
    ("heartbeat_timeout", "d"), ("ramp_rate", "d"), ("telemetry_every", "Q"),
    ("run_id", "Q"),
)  # fmt: skip
#: the arrays after the header, in order, with their dtypes and length fields
SET_ARRAYS: tuple[tuple[str, str, str], ...] = (
    ("ref", "<f8", "n_samples"), ("mpf", "<f8", "n_mpf"), ("mpi", "<i8", "n_mpi"),
    ("msf", "<f8", "n_msf"), ("msi", "<i8", "n_msi"),
)  # fmt: skip
MODES = {"open": 0, "feedback": 1, "feedforward": 2, "both": 3}

_SET_FMT = "<8sIIQ" + "".join(code for _, code in SET_FIELDS)
_PLANT_FIELDS: tuple[tuple[str, str], ...] = (
    ("fs", "d"), ("pkind", "q"), ("n_ppf", "Q"), ("n_ppi", "Q"), ("n_psf", "Q"),
    ("n_psi", "Q"), ("g_a00", "d"), ("g_a01", "d"), ("g_a10", "d"), ("g_a11", "d"),
    ("g_b0", "d"), ("g_b1", "d"), ("g_c0", "d"), ("g_c1", "d"), ("gx0", "d"), ("gx1", "d"),
    ("n_delay", "Q"), ("q", "d"), ("n_noise", "Q"),
)  # fmt: skip
_PLANT_FMT = "<8sIIQ" + "".join(code for _, code in _PLANT_FIELDS)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype="<f8").reshape(-1)


def _i64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype="<i8").reshape(-1)


def encode_set(fields: dict, ref, mpf=(), mpi=(), msf=(), msi=()) -> bytes:
    """The bytes of a parameter set from its header fields and arrays.

    Parameters
    ----------
    fields : dict
        Every name of :data:`SET_FIELDS` except ``n_samples`` and the ``n_m*`` counts,
        which are taken from the arrays.
    ref, mpf, mpi, msf, msi : array_like
        The arrays of docs/target.md (``mpi``/``msi`` integer).

    Returns
    -------
    bytes
        The set: 512-byte header, then the arrays, little-endian.
    """
    arrays = [_f64(ref), _f64(mpf), _i64(mpi), _f64(msf), _i64(msi)]
    values = dict(fields)
    for (_, _, count), arr in zip(SET_ARRAYS, arrays, strict=True):
        values[count] = arr.size
    missing = [name for name, _ in SET_FIELDS if name not in values]
    if missing:
        raise ValueError(f"fields: missing {missing}")
    total = SET_HEADER + 8 * sum(a.size for a in arrays)
    head = struct.pack(
        _SET_FMT, SET_MAGIC, SET_VERSION, SET_HEADER, total,
        *(int(values[n]) if c in "Qq" else float(values[n]) for n, c in SET_FIELDS),
    )  # fmt: skip
    return head.ljust(SET_HEADER, b"\0") + b"".join(a.tobytes() for a in arrays)


def set_hash(blob: bytes) -> bytes:
    """The set hash: SHA-256 of the whole set (32 bytes)."""
    return hashlib.sha256(blob).digest()


def decode_set(blob: bytes) -> dict:
    """The fields and arrays of a set (the inverse of :func:`encode_set`).

    Checks only the framing (magic, version, sizes); the target checks the values.

    Returns
    -------
    dict
        ``version``, ``total_bytes``, every name of :data:`SET_FIELDS`, and the arrays
        ``ref``, ``mpf``, ``mpi``, ``msf``, ``msi`` (read-only views of ``blob``).
    """
    if len(blob) < SET_HEADER:
        raise ValueError(f"blob: {len(blob)} bytes, shorter than the {SET_HEADER}-byte header")
    magic, version, header, total, *vals = struct.unpack_from(_SET_FMT, blob)
    if magic != SET_MAGIC or header != SET_HEADER:
        raise ValueError("blob: not a parameter set (magic or header size)")
    if version != SET_VERSION:
        raise ValueError(f"blob: format version {version}, expected {SET_VERSION}")
    out: dict = {"version": version, "total_bytes": total}
    out.update(zip((name for name, _ in SET_FIELDS), vals, strict=True))
    if total != len(blob) or total != SET_HEADER + 8 * sum(out[c] for _, _, c in SET_ARRAYS):
        raise ValueError(f"blob: {len(blob)} bytes, total_bytes {total}, counts disagree")
    off = SET_HEADER
    for name, dtype, count in SET_ARRAYS:
        out[name] = np.frombuffer(blob, dtype=dtype, count=out[count], offset=off)
        off += 8 * out[count]
    return out


def _run_fields(
    overrun: tuple[int, int, int],
    heartbeat_timeout: float,
    ramp_rate: float,
    telemetry_every: int,
    run_id: int,
) -> dict:
    """The run's safety and bookkeeping fields (28-34)."""
    ignore, max_total, max_row = overrun
    return {
        "overrun_ignore": ignore, "overrun_max_total": max_total, "overrun_max_row": max_row,
        "heartbeat_timeout": heartbeat_timeout, "ramp_rate": ramp_rate,
        "telemetry_every": telemetry_every, "run_id": run_id,
    }  # fmt: skip


def _filter_fields(f: DiscreteLTI, fx) -> dict:
    """F as ``lti2_coefs`` sees it (``f_*``), and its state ``fx``."""
    names = ("f_a00", "f_a01", "f_a10", "f_a11", "f_b0", "f_b1", "f_c0", "f_c1", "f_d")
    vals = (f.A[0, 0], f.A[0, 1], f.A[1, 0], f.A[1, 1], f.B[0], f.B[1], f.C[0], f.C[1], f.D)
    out = {n: float(v) for n, v in zip(names, vals, strict=True)}
    out.update(fx0=float(fx[0]), fx1=float(fx[1]))
    return out


def from_controller(
    controller: Controller,
    r,
    *,
    mode_open: bool = False,
    overrun: tuple[int, int, int] = (0, 0, 0),
    heartbeat_timeout: float = 0.5,
    ramp_rate: float = 50.0,
    telemetry_every: int = 1,
    run_id: int = 0,
) -> bytes:
    """A parameter set running ``controller`` over the reference ``r``.

    The controller's present state is the run's initial state (call ``controller.reset()``
    first for a fresh run): F's state, the integrator, and the feedforward's ``[z, y*]`` and
    model state, all as :func:`~msmctl.blocks.loop.run_closed_loop` would start from them.

    Parameters
    ----------
    controller : msmctl.blocks.loop.Controller
        Mode, filter F (``controller.sensor.filter``), PI, feedforward, ``fs`` and limits.
    r : array_like
        Reference (m); with ``mode_open`` the current to command (A).
    mode_open : bool
        An open-loop run (mode 0): see :func:`open_loop`; the PI and the feedforward are
        left out, the filter still runs on the readings.
    overrun : (int, int, int)
        ``(ignore, max_total, max_row)``: fields 28-30 (0: never disarm).
    heartbeat_timeout, ramp_rate : float
        Host silence (s) that ramps to 0 A, and that ramp's slope (A/s).
    telemetry_every, run_id : int
        Telemetry decimation (ticks) and the host's label for the run.

    Returns
    -------
    bytes
        The set (see :func:`encode_set`).
    """
    opts = dict(
        overrun=overrun,
        heartbeat_timeout=heartbeat_timeout,
        ramp_rate=ramp_rate,
        telemetry_every=telemetry_every,
        run_id=run_id,
    )
    c = controller
    if mode_open:
        return open_loop(
            r, fs=c.fs, u_lo=c.u_lo, u_hi=c.u_hi, sensor_filter=c.sensor.filter, fx=c.fx, **opts
        )
    fields = {"fs": c.fs, "mode": MODES[c.mode], "u_lo": c.u_lo, "u_hi": c.u_hi}
    fields.update(_filter_fields(c.sensor.filter, c.fx))
    kp, ki = (c.pi.kp, c.pi.ki) if c.pi is not None else (0.0, 0.0)
    fields.update(kp=kp, ki=ki, integ0=float(c.pi_state[0]))
    # ff_state[1] is the loop's y_model in every closed-loop mode, so z0/y0 always go in;
    # the model only where the feedforward runs
    fields.update(z0=float(c.ff_state[0]), y0=float(c.ff_state[1]))
    arrays: tuple = ((), (), (), ())
    if c.use_ff:
        ff = c.ff
        if ff.fs != c.fs:  # the loop takes Ts from the controller and h from the ff
            raise ValueError(f"controller.ff.fs: {ff.fs!r} Hz, the controller runs at {c.fs!r}")
        fields.update(K=ff.K, substeps=ff.substeps, mkind=c.mkind)
        arrays = (c.mpf, c.mpi, c.msf, c.msi)
    else:
        fields.update(K=0.0, substeps=1, mkind=KIND_LINEAR)
    fields.update(_run_fields(**opts))
    return encode_set(fields, r, *arrays)


def open_loop(
    current,
    *,
    fs: float,
    u_lo: float,
    u_hi: float,
    sensor_filter: DiscreteLTI | None = None,
    fx=(0.0, 0.0),
    overrun: tuple[int, int, int] = (0, 0, 0),
    heartbeat_timeout: float = 0.5,
    ramp_rate: float = 50.0,
    telemetry_every: int = 1,
    run_id: int = 0,
) -> bytes:
    """An open-loop parameter set: command ``current`` (A), limited to ``[u_lo, u_hi]``.

    Parameters
    ----------
    current : array_like
        The current of each sample (A).
    fs, u_lo, u_hi : float
        Sampling rate (Hz) and current limits (A).
    sensor_filter : DiscreteLTI, optional
        F, run on the readings for the log's ``y``; none (``y = y_meas``) by default.
    fx : array_like
        F's initial state.
    overrun, heartbeat_timeout, ramp_rate, telemetry_every, run_id
        As for :func:`from_controller`.

    Returns
    -------
    bytes
        The set (mode 0, no PI, no feedforward model).
    """
    fields = {"fs": float(fs), "mode": MODES["open"], "u_lo": float(u_lo), "u_hi": float(u_hi)}
    if sensor_filter is None:
        sensor_filter, fx = DiscreteLTI(([1.0], [1.0]), fs), (0.0, 0.0)
    fields.update(_filter_fields(sensor_filter, fx))
    fields.update(kp=0.0, ki=0.0, integ0=0.0, K=0.0, substeps=1, mkind=KIND_LINEAR, z0=0.0, y0=0.0)
    fields.update(_run_fields(overrun, heartbeat_timeout, ramp_rate, telemetry_every, run_id))
    return encode_set(fields, current)


def encode_plant(plant: Plant, noise, quantisation: float) -> bytes:
    """The sim plant file (docs/target.md, section 2) of ``plant`` in its present state.

    G is written as the kernel sees it (``plant.G.A``, ``B``, ``C``, zero-padded to second
    order), with the state ``plant.gx``; the delay line's contents are rotated so that the
    file's position 0 is ``plant.dpos`` (call ``plant.reset()`` first for a fresh run).

    Parameters
    ----------
    plant : msmctl.blocks.loop.Plant
        The actuator: hysteresis model (or none), delay and G.
    noise : array_like
        The laser's noise samples (m), one per sample; a run may be at most this long.
    quantisation : float
        Reading quantisation step (m), 0 for none.

    Returns
    -------
    bytes
        The plant file.
    """
    q = float(quantisation)
    if not (math.isfinite(q) and q >= 0):
        raise ValueError(f"quantisation: expected a finite step >= 0 m, got {q!r}")
    G = plant.G
    dbuf = np.roll(_f64(plant.dbuf), -int(plant.dpos[0]))
    arrays = [_f64(plant.hpf), _i64(plant.hpi), _f64(plant.hsf), _i64(plant.hsi), dbuf, _f64(noise)]
    values = (
        plant.fs, plant.kind, *(a.size for a in arrays[:4]),
        G.A[0, 0], G.A[0, 1], G.A[1, 0], G.A[1, 1], G.B[0], G.B[1], G.C[0], G.C[1],
        plant.gx[0], plant.gx[1], dbuf.size, q, arrays[5].size,
    )  # fmt: skip
    total = PLANT_HEADER + 8 * sum(a.size for a in arrays)
    head = struct.pack(
        _PLANT_FMT, PLANT_MAGIC, PLANT_VERSION, PLANT_HEADER, total,
        *(int(v) if c in "Qq" else float(v) for v, (_, c) in zip(values, _PLANT_FIELDS,
                                                                 strict=True)),
    )  # fmt: skip
    return head.ljust(PLANT_HEADER, b"\0") + b"".join(a.tobytes() for a in arrays)
