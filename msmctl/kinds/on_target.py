"""One run of a kind on msmtarget: its parameter set up, its log back, as signals.

Every kind that runs on hardware compiles its run into a parameter set
(:mod:`msmctl.backends.paramset`) and calls :func:`run_on_link`; the log comes back as
the same signals the simulation stores (:func:`log_signals`), so a rig's run and a
simulated one go through the same metrics. A log the target kept from an earlier attempt
of the same set (the host was killed, interrupted, or could not write its file) is stored
first, through the link's ``on_recovered``, and only then forgotten by the target.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from msmctl.backends import protocol as proto
from msmctl.backends.paramset import decode_set
from msmctl.backends.udp import (
    Link,
    Session,
    TargetError,
    TargetRun,
    fetch_kept,
    run_set,
)
from msmctl.store import RunResult

#: signals of a log, in the simulation's names, and their units (closed loop)
LOG_SIGNALS = ("r", "u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")
CLOSED_UNITS = {
    "r": "m",
    "u": "A",
    "u_ff": "A",
    "u_fb": "A",
    "x": "m",
    "h": "m",
    "y_meas": "m",
    "y": "m",
    "y_model": "m",
}
OPEN_UNITS = {**CLOSED_UNITS, "r": "A"}


def log_signals(
    recs: np.ndarray, fs: float, open_loop: bool = False
) -> dict[str, tuple[np.ndarray, str]]:
    """The log as run-file signals: ``t`` (s) and :data:`LOG_SIGNALS`, plus the target's
    per-tick diagnostics ``tick_wake_latency`` and ``tick_exec_time`` (s) and
    ``target_flags`` (bit 0 clamped by the rated range, 1 SWAP applied, 2 overrun, 3
    ramping to 0 A)."""
    units = OPEN_UNITS if open_loop else CLOSED_UNITS
    n = recs.size
    out: dict[str, tuple[np.ndarray, str]] = {"t": (np.arange(n, dtype=np.float64) / fs, "s")}
    for name in LOG_SIGNALS:
        out[name] = (np.ascontiguousarray(recs[name], dtype=np.float64), units[name])
    out["tick_wake_latency"] = (recs["wake_ns"].astype(np.float64) * 1e-9, "s")
    out["tick_exec_time"] = (recs["exec_ns"].astype(np.float64) * 1e-9, "s")
    out["target_flags"] = (recs["flags"].astype(np.float64), "1")
    return out


def target_metrics(run: TargetRun, info: dict) -> dict[str, Any]:
    """The run's ``target_*`` metrics: its I/O, the overruns, clamps and swaps counted,
    and the wake-up latency and execution time percentiles (s)."""
    st = run.stats or {}
    m: dict[str, Any] = {
        "target_io": str(info.get("io", "")),
        "target_log_lossless": int(run.lossless),
    }
    for key in ("overruns", "overruns_max_row", "clamps", "swaps", "swaps_late"):
        if key in st:
            m[f"target_{key}"] = int(st[key])
    for key in ("wake_p50", "wake_p99", "wake_max", "exec_p50", "exec_p99", "exec_max"):
        if f"{key}_ns" in st:
            m[f"target_{key}_s"] = st[f"{key}_ns"] * 1e-9
    return m


def recovered_result(
    kept: TargetRun, blob: bytes, what: str = "recovered from the target"
) -> RunResult:
    """A log as a run result of its own: its raw signals, the status from how the target
    ended the run (a completed run stays completed: only its storing was cut short)."""
    s = decode_set(blob)
    recs = kept.records
    if hashlib.sha256(blob).digest() == kept.set_hash:
        open_loop, total = int(s["mode"]) == 0, f" of {int(s['n_samples'])}"
    else:  # another phase of the run (same fs): open loop has neither share of a current
        open_loop, total = not (np.any(recs["u_ff"]) or np.any(recs["u_fb"])), ""
    msg = f"{what}: {kept.message or kept.status}; {recs.size}{total} samples"
    return RunResult(
        signals=log_signals(kept.records, float(s["fs"]), open_loop),
        metrics={"n_samples": int(kept.records.size), "recovered": 1},
        status=kept.status,
        message=msg,
    )


def keep_phase(link: Link, run: TargetRun, blob: bytes, phase: str) -> None:
    """Let the target forget the log of one phase of a run of several (an identification's
    excitation, validation, control), once the host holds it safely: written by the
    runner (``link.on_phase``) as a file of its own that it removes when the whole run is
    stored, so a host that dies before that leaves the phase on disk."""
    if link.on_phase is not None and run.lossless:
        link.on_phase(recovered_result(run, blob, f"the {phase} phase of a run"), phase)
    run.discard()


def run_on_link(
    link: Link,
    blob: bytes,
    *,
    progress=None,
    on_records=None,
    work=None,
    session: Session | None = None,
) -> tuple[TargetRun, dict]:
    """Run one parameter set on the target behind ``link``; returns ``(run, target
    info)``. The session ends (BYE) when the log is fetched; the caller stores the run,
    then calls ``run.discard()``, which tells the target, in a session of its own, to
    forget the log.

    A kept log of the same set is stored first (``link.on_recovered``) and discarded; a
    kept log of another set raises :class:`TargetError` (it is another run's: running
    that spec again into the same folder stores it).
    """
    sess = session or link.open()
    try:
        info = dict(sess.target)
        if info.get("pending"):
            _recover(link, sess, blob)
        run = run_set(sess, blob, progress=progress, on_records=on_records, work=work)
    finally:
        if session is None:
            sess.close()  # BYE: the target is free while the host stores the run
    if not run.lossless:
        run = _refetch(link, run)
    set_hash = run.set_hash

    def discard() -> None:
        # in a session of its own: the target forgets the log only once it is stored
        with link.open() as s:
            s.request(proto.DISCARD, set_hash)

    run.discard = discard if run.lossless else (lambda: None)
    return run, info


def _refetch(link: Link, run: TargetRun) -> TargetRun:
    """The whole log of a run whose session was lost (a network outage the target took for
    a lost host, or a target restarted at once): fetched in a new session if the target is
    there and still keeps it, else ``run`` as the telemetry left it."""
    try:
        with link.open(timeout=1.0) as sess:
            kept = fetch_kept(sess, run.set_hash)
    except (TargetError, OSError):
        return run
    if kept is None:
        return run
    kept.message = f"{kept.message} (the session was lost; the log was fetched anew)"
    return kept


def _recover(link: Link, sess: Session, blob: bytes) -> None:
    """Store the log the target keeps, if it is of this run: this very set, or another
    phase of the same run (an identification's excitation when its validation comes
    first again: the sets of one run carry the run's tag as their ``run_id``)."""
    set_hash = hashlib.sha256(blob).digest()
    info = sess.loginfo()
    ours = info["set_hash"] == set_hash or (link.run_tag and info["run_id"] == link.run_tag)
    if not ours:
        raise TargetError(
            f"the target keeps the log of another run (set {info['set_hash'].hex()[:12]}, "
            f"{info['records']} samples) that was never stored: run the spec it belongs to "
            "again, into the same --out, to store it"
        )
    if link.on_recovered is None:
        raise TargetError(
            "the target keeps an unstored log of this run; only the msmctl "
            "runner can store it (msmctl run ... --backend udp)"
        )
    kept = fetch_kept(sess)
    if kept is None:
        return
    link.on_recovered(recovered_result(kept, blob))
    kept.discard()
    sess.target["pending"] = False


__all__ = [
    "Link",
    "TargetError",
    "keep_phase",
    "log_signals",
    "recovered_result",
    "run_on_link",
    "target_metrics",
]
