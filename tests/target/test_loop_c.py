"""msmtarget's loop (target/*.c) against msmctl's numba kernel, bit for bit.

``msmtarget-replay`` runs a parameter set on the sim plant file unpaced and writes the log;
every signal of every record must equal :func:`msmctl.blocks.loop.run_closed_loop`'s to the
last bit (compared as uint64 views, so even the sign of a zero counts). Then sets the
target must refuse, each with its reason and field, under ASan and UBSan.
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from msmctl.backends import paramset as ps
from msmctl.blocks.feedforward import Feedforward
from msmctl.blocks.hysteresis import KP, PiecewiseActuator, Preisach
from msmctl.blocks.loop import Controller, Plant, run_closed_loop
from msmctl.blocks.lti import actuator_tf, lti2_next, lti2_out
from msmctl.blocks.pi import DiscretePI, saturate
from msmctl.blocks.sensor import Sensor, measure
from msmctl.thesis import ACTUATOR_DELAY_S

TARGET = ROOT / "target"
FS = 2000.0
N = 3000
Q = 1e-7  # reading quantisation, m
SIGNALS = ("u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")
RECORD = np.dtype(
    [("k", "<u8")]
    + [(n, "<f8") for n in ("r", *SIGNALS)]
    + [(n, "<u4") for n in ("flags", "wake_ns", "exec_ns", "reserved")]
)
# sanitizer flags of the Makefile's asan target
ASAN_CFLAGS = (
    "-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer"
)
OWN_SOURCES = ("params.c", "hyst.c", "loop.c", "io_sim.c", "replay.c")


def _make(*args: str) -> bool:
    return subprocess.run(["make", "-C", str(TARGET), *args], capture_output=True).returncode == 0


def _cc(out: Path, cflags: str) -> None:
    """The replay program from this half of the target alone (the fallback when the rest
    of the library does not build yet)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [
        "cc",
        "-std=c11",
        "-D_POSIX_C_SOURCE=200809L",
        "-D_DEFAULT_SOURCE",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-ffp-contract=off",
        "-fno-fast-math",
        *cflags.split(),
        *(str(TARGET / s) for s in OWN_SOURCES),
        "-o",
        str(out),
        "-lm",
    ]
    subprocess.run(cmd, check=True, capture_output=True)


@pytest.fixture(scope="session")
def replay(tmp_path_factory) -> dict[str, Path]:
    """``{"plain": ..., "asan": ...}``: msmtarget-replay, built once per session."""
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("no C compiler (cc) or make")
    if not Path("/usr/include/openssl/sha.h").exists():
        pytest.skip("no OpenSSL headers (libssl-dev): the target does not build")
    plain, asan = TARGET / "build" / "msmtarget-replay", TARGET / "build-asan" / "msmtarget-replay"
    if not _make("build/msmtarget-replay"):
        plain = tmp_path_factory.mktemp("build") / "msmtarget-replay"
        _cc(plain, "-O2 -g")
    # the whole asan target needs the daemon too; its replay program alone will do
    if not (
        _make("asan")
        or _make("BUILD=build-asan", f"CFLAGS={ASAN_CFLAGS}", "build-asan/msmtarget-replay")
    ):
        asan = tmp_path_factory.mktemp("build-asan") / "msmtarget-replay"
        _cc(asan, ASAN_CFLAGS)
    return {"plain": plain, "asan": asan}


def run_replay(exe: Path, tmp: Path, blob: bytes, plant: bytes, *extra: str):
    """Run ``exe`` on a set and a plant file: ``(exit code, stdout, records)``."""
    (tmp / "run.set").write_bytes(blob)
    (tmp / "run.plant").write_bytes(plant)
    log = tmp / "run.log"
    log.unlink(missing_ok=True)
    env = dict(
        os.environ,
        ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
        UBSAN_OPTIONS="print_stacktrace=1",
    )
    p = subprocess.run(
        [str(exe), str(tmp / "run.set"), str(tmp / "run.plant"), str(log), *extra],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert "runtime error" not in p.stderr and "Sanitizer" not in p.stderr, p.stderr
    recs = np.fromfile(log, dtype=RECORD) if log.exists() else np.zeros(0, RECORD)
    return p.returncode, p.stdout.strip(), recs


def assert_bits(expected: dict[str, np.ndarray], recs: np.ndarray, names=SIGNALS) -> None:
    for name in names:
        a = np.ascontiguousarray(expected[name], dtype=np.float64)
        b = np.ascontiguousarray(recs[name])
        assert a.shape == b.shape, f"{name}: {a.shape} vs {b.shape}"
        bad = np.flatnonzero(a.view(np.uint64) != b.view(np.uint64))
        assert bad.size == 0, (
            f"{name}: {bad.size} samples differ, first at {bad[0]}: "
            f"{a[bad[0]]!r} (numba) vs {b[bad[0]]!r} (C)"
        )


# --- configurations ----------------------------------------------------------------------
def thesis_plant() -> Plant:
    """The actuator: staircase hysteresis, unit-gain G, 2 ms delay."""
    return Plant(PiecewiseActuator(), actuator_tf(normalised=True), ACTUATOR_DELAY_S, FS)


def linear_plant() -> Plant:
    return Plant(None, actuator_tf(), ACTUATOR_DELAY_S, FS)


def preisach(evaluator: str, offset: float = 110e-6) -> Preisach:
    """A random-density mesh scaled to the actuator's 0..220 um."""
    w = Preisach.grid(n=12, density="random", seed=3).weights.sum()
    return Preisach.grid(
        n=12, density="random", seed=3, scale=110e-6 / w, offset=offset, evaluator=evaluator
    )


MODELS = {
    "relay": lambda: preisach("relay"),
    "fast": lambda: preisach("fast"),
    "piecewise": PiecewiseActuator,
    "kp": KP.actuator_staircase,
}


def reference(n: int = N) -> np.ndarray:
    """A decaying sine over most of the stroke (m): reversals at every level, inner loops."""
    t = np.arange(n) / FS
    return 1.1e-4 + 0.95e-4 * np.sin(2 * np.pi * 2.0 * t) * np.exp(-0.8 * t)


def controller(
    mode: str,
    model: str | None = None,
    substeps: int = 1,
    K: float = 1e6,
    kp: float = 11272.7,
    ki: float = 306084.0,
) -> Controller:
    """PI gains near design_pi's for the thesis G and F (any gains do for bits)."""
    pi = DiscretePI(kp, ki, FS) if mode != "feedforward" else None
    ff = Feedforward(MODELS[model](), K, FS, substeps) if model else None
    return Controller(mode, Sensor.laser(FS), pi, ff, FS)


def noise(n: int = N, seed: int = 11) -> np.ndarray:
    return Sensor.laser(FS).noise(n, seed)


def closed_loop_case(
    exe: Path, tmp: Path, plant: Plant, ctl: Controller, r: np.ndarray, q: float = Q, seed: int = 11
):
    nz = noise(r.size, seed)
    blob = ps.from_controller(ctl, r)
    pfile = ps.encode_plant(plant, nz, q)
    sig, done = run_closed_loop(plant, ctl, r, nz, q)
    code, out, recs = run_replay(exe, tmp, blob, pfile)
    return sig, done, code, out, recs


CASES = [
    # (plant, mode, model, substeps, build)
    ("thesis", "feedback", None, 1, "plain"),
    ("linear", "feedback", None, 1, "asan"),
    ("thesis", "feedforward", "relay", 1, "plain"),
    ("thesis", "feedforward", "fast", 4, "asan"),
    ("thesis", "feedforward", "piecewise", 1, "plain"),
    ("thesis", "feedforward", "kp", 4, "plain"),
    ("thesis", "both", "relay", 4, "asan"),
    ("thesis", "both", "fast", 1, "plain"),
    ("thesis", "both", "piecewise", 4, "asan"),
    ("thesis", "both", "kp", 1, "asan"),
    ("linear", "both", "fast", 1, "plain"),
]


@pytest.mark.parametrize(
    ("plant", "mode", "model", "substeps", "build"),
    [
        # the first linear case stays in make test-fast
        c if c == CASES[1] else pytest.param(*c, marks=pytest.mark.slow)
        for c in CASES
    ],
)
def test_closed_loop_bit_for_bit(replay, tmp_path, plant, mode, model, substeps, build):
    p = thesis_plant() if plant == "thesis" else linear_plant()
    r = reference() if plant == "thesis" else np.full(N, 1e-4)
    sig, done, code, out, recs = closed_loop_case(
        replay[build], tmp_path, p, controller(mode, model, substeps), r
    )
    assert done == N
    assert code == 0 and out == f"end=1 records={N}"
    assert np.array_equal(recs["k"], np.arange(N))
    assert_bits(sig, recs)
    assert_bits({"r": r}, recs, ("r",))
    assert not np.any(recs["flags"])


def test_feedback_on_a_feedforward_controller_keeps_y_model(replay, tmp_path):
    # the kernel reports ff_state[1] as y_model in every mode: with a feedforward object
    # but mode feedback that is y0, constant; the set carries it
    ctl = controller("feedback")
    ctl.ff = Feedforward(preisach("fast", offset=120e-6), 1e6, FS)
    ctl.reset()
    sig, done, code, _, recs = closed_loop_case(
        replay["plain"], tmp_path, thesis_plant(), ctl, reference(2000)
    )
    assert done == 2000 and code == 0 and sig["y_model"][0] != 0.0
    assert_bits(sig, recs)


def test_divergence_ends_at_the_same_sample(replay, tmp_path):
    # an unstable G (a pole at +40 rad/s) that a weak PI cannot hold: x passes 1e6 m
    p = Plant(None, ([1.0], [1.0, -40.0]), ACTUATOR_DELAY_S, FS)
    ctl = Controller("feedback", Sensor(FS, filter_hz=None), DiscretePI(1.0, 0.0, FS), None, FS)
    sig, done, code, out, recs = closed_loop_case(
        replay["asan"], tmp_path, p, ctl, np.full(N, 1e-4), q=0.0
    )
    assert 0 < done < N
    assert code == 0 and out == f"end=5 records={done}"
    assert_bits(sig, recs)


def test_open_loop_matches_the_plant_driven_by_the_same_current(replay, tmp_path):
    n = 4000
    rng = np.random.default_rng(4)
    t = np.arange(n) / FS
    # a triangle over the whole range, a little beyond both limits, with a dither
    current = 2.5 + 2.8 * (2.0 * np.abs(2.0 * (t % 1.0) - 1.0) - 1.0) + rng.normal(0, 0.05, n)
    plant, nz, ctl = thesis_plant(), noise(n, 3), controller("feedback")
    blob = ps.from_controller(ctl, current, mode_open=True)
    code, out, recs = run_replay(replay["asan"], tmp_path, blob, ps.encode_plant(plant, nz, Q))
    assert code == 0 and out == f"end=1 records={n}"
    # the plant in Python, sample by sample, and F on its readings
    f, fx = ctl.sensor.filter, ctl.fx.copy()
    exp = {k: np.empty(n) for k in ("u", "x", "h", "y_meas", "y")}
    for k in range(n):
        x = plant.output()
        y_meas = measure(x, nz[k], Q)
        exp["y"][k] = lti2_out(f.C[0], f.C[1], f.D, fx[0], fx[1], y_meas)
        fx[0], fx[1] = lti2_next(
            f.A[0, 0], f.A[0, 1], f.A[1, 0], f.A[1, 1], f.B[0], f.B[1], fx[0], fx[1], y_meas
        )
        u = saturate(current[k], ctl.u_lo, ctl.u_hi)
        exp["h"][k] = plant.advance(u)
        exp["u"][k], exp["x"][k], exp["y_meas"][k] = u, x, y_meas
    assert_bits(exp, recs, tuple(exp))
    zeros = np.zeros(n)
    assert_bits(
        {"r": current, "u_ff": zeros, "u_fb": zeros, "y_model": zeros},
        recs,
        ("r", "u_ff", "u_fb", "y_model"),
    )


def test_set_round_trip():
    ctl = controller("both", "fast", 4)
    r = reference(100)
    blob = ps.from_controller(ctl, r, run_id=7, overrun=(10, 20, 3))
    d = ps.decode_set(blob)
    assert d["total_bytes"] == len(blob) and len(ps.set_hash(blob)) == 32
    assert (d["mode"], d["substeps"], d["mkind"], d["run_id"]) == (3, 4, 1, 7)
    assert (d["overrun_ignore"], d["overrun_max_total"], d["overrun_max_row"]) == (10, 20, 3)
    assert np.array_equal(d["ref"], r) and np.array_equal(d["mpi"], ctl.mpi)
    assert np.array_equal(d["msi"], ctl.msi) and d["y0"] == ctl.ff_state[1]
    fields = {k: d[k] for k, _ in ps.SET_FIELDS}
    assert ps.encode_set(fields, d["ref"], d["mpf"], d["mpi"], d["msf"], d["msi"]) == blob


# --- refused sets ---------------------------------------------------------------------
def _valid(model: str = "relay") -> tuple[dict, dict]:
    d = ps.decode_set(ps.from_controller(controller("both", model), reference(500)))
    arrays = {k: np.array(d[k]) for k, _, _ in ps.SET_ARRAYS}
    return {k: d[k] for k, _ in ps.SET_FIELDS}, arrays


def _encode(fields: dict, arrays: dict) -> bytes:
    return ps.encode_set(fields, *(arrays[k] for k, _, _ in ps.SET_ARRAYS))


def _with(model="relay", **changes) -> bytes:
    fields, arrays = _valid(model)
    for k, v in changes.items():
        (arrays if k in arrays else fields)[k] = v
    return _encode(fields, arrays)


def _nan_weight() -> bytes:
    fields, arrays = _valid("relay")
    L = int(arrays["mpi"][0])
    arrays["mpf"][2 + 2 * L + 5] = np.nan
    return _encode(fields, arrays)


def _patched(offset: int, fmt: str, value) -> bytes:
    blob = bytearray(_with())
    struct.pack_into(fmt, blob, offset, value)
    return bytes(blob)


def _billion_relays() -> bytes:
    # the header claims 1e9 relays and is consistent with itself (total_bytes), nothing
    # else follows: the target must refuse on the counts, before allocating anything
    blob = bytearray(_with())
    L = 10**9
    n_samples = struct.unpack_from("<Q", blob, 24 + 8 * 1)[0]
    struct.pack_into("<Q", blob, 24 + 8 * 22, 2 + 3 * L)
    struct.pack_into("<Q", blob, 24 + 8 * 24, L)
    struct.pack_into("<Q", blob, 16, 512 + 8 * (n_samples + 2 + 3 * L + 1 + L))
    return bytes(blob[: 512 + 8 * (n_samples + 1)])


def _fast_stack_out_of_range() -> bytes:
    fields, arrays = _valid("fast")
    arrays["msi"][0] = 10**6  # the stack's top index
    return _encode(fields, arrays)


REFUSED = {
    # name: (blob, reason, field)
    "nan weight": (_nan_weight, 8, 101),
    "1e9 relays": (_billion_relays, 5, 22),
    "negative fs": (lambda: _with(fs=-2000.0), 6, 0),
    "u_hi above rated": (lambda: _with(u_hi=6.0), 7, 4),
    "u_lo below rated": (lambda: _with(u_lo=-1.0), 7, 3),
    "u_lo >= u_hi": (lambda: _with(u_lo=3.0, u_hi=3.0), 7, 4),
    "truncated": (lambda: _with()[:-8], 4, 0),
    "truncated header": (lambda: _with()[:300], 4, 0),
    "wrong magic": (lambda: b"MSMQSET\0" + _with()[8:], 2, 0),
    "version 2": (lambda: _patched(8, "<I", 2), 1, 0),
    "inf kp": (lambda: _with(kp=np.inf), 8, 16),
    "nan reference": (lambda: _with(ref=np.r_[reference(499), np.nan]), 8, 100),
    "substeps 0": (lambda: _with(substeps=0), 10, 20),
    "negative K": (lambda: _with(K=-1.0), 10, 19),
    "mode 4": (lambda: _with(mode=4), 10, 2),
    "heartbeat 20 s": (lambda: _with(heartbeat_timeout=20.0), 10, 31),
    "feedforward without model": (lambda: _with(mkind=-1, mpf=[], mpi=[], msf=[], msi=[]), 9, 21),
    "fast stack index": (_fast_stack_out_of_range, 9, 21),
    "relay state 0.5": (lambda: _with(msf=np.r_[0.5, -np.ones(77)]), 9, 21),
}


@pytest.mark.parametrize("name", list(REFUSED))
def test_refused_sets(replay, tmp_path, name):
    make, reason, field = REFUSED[name]
    plant = ps.encode_plant(thesis_plant(), noise(500), Q)
    code, out, recs = run_replay(replay["asan"], tmp_path, make(), plant)
    assert (code, out) == (2, f"refused reason={reason} field={field}")
    assert recs.size == 0


def test_plant_refuses_another_rate_or_a_longer_run(replay, tmp_path):
    blob = ps.from_controller(controller("feedback"), reference(500))
    other = Plant(PiecewiseActuator(), actuator_tf(normalised=True), ACTUATOR_DELAY_S, 1000.0)
    for plant in (
        ps.encode_plant(other, noise(500), Q),
        ps.encode_plant(thesis_plant(), noise(499), Q),
    ):
        code, out, _ = run_replay(replay["asan"], tmp_path, blob, plant)
        assert (code, out) == (2, "refused reason=15 field=0")


def test_rated_range_from_the_command_line(replay, tmp_path):
    blob = ps.from_controller(controller("feedback"), reference(500))
    plant = ps.encode_plant(thesis_plant(), noise(500), Q)
    code, out, _ = run_replay(replay["asan"], tmp_path, blob, plant, "--rated", "0", "4")
    assert (code, out) == (2, "refused reason=7 field=4")
