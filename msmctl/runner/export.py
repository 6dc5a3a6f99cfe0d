"""``msmctl export``: the numbers a target msmctl does not drive needs to run a spec.

A lab whose rig runs a Simulink Real-Time or dSPACE model keeps its target; it takes from
msmctl, per run of a spec's grid, the sampling rate, the PI (gains and discrete
coefficients), the sensor filter F (discrete state space and transfer function), the
feedforward's K, sub-steps and hysteresis model, the current limits and the reference (or,
for the open-loop kinds, the excitation current) with its time vector. The numbers are
built from the very objects a simulated run uses (:func:`msmctl.build.build_blocks`, the
:class:`~msmctl.blocks.loop.Controller`), and every run carries its spec's config hash and
the SHA-256 of the msmtarget parameter set of the same run
(:func:`msmctl.backends.paramset.from_controller` with the default run policy), so a rig's
log can be tied to the set.

:data:`VARIABLES` lists every variable with its shape and unit (docs/export.md is that
table). Formats: MATLAB v5 ``.mat`` (``scipy.io.savemat``: one struct per run, ``run1``,
``run2``, ..., and ``export`` describing the file), JSON and HDF5. The file is written
under a temporary name next to ``out`` and renamed, so a failed export leaves nothing.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from msmctl.backends.paramset import MODES, from_controller, open_loop, set_hash
from msmctl.blocks.feedforward import STABILITY_LIMIT
from msmctl.build import build_blocks
from msmctl.errors import SpecError
from msmctl.kinds.identify import excitation_input
from msmctl.safety import RATED_CURRENT, check_current_limits
from msmctl.signals import generate, time_vector
from msmctl.spec import RunConfig

#: the export file's layout version (``export.version``)
EXPORT_VERSION = 1
FORMATS = ("mat", "json", "h5")
#: suffix -> format, for ``--out`` without ``--format``
SUFFIXES = {".mat": "mat", ".json": "json", ".h5": "h5", ".hdf5": "h5"}

#: every variable of a run: (path in the run's struct, shape, unit, meaning); ``N`` is
#: ``n_samples``, ``L`` the model's relay (or operator) count, ``n`` F's order. Variables
#: marked "tracking" exist for tracking runs only (open-loop runs have ``excitation``
#: instead of ``ref``).
VARIABLES: tuple[tuple[str, str, str, str], ...] = (
    ("name", "char", "", "the spec's name"),
    ("label", "char", "", "the grid point's label (run file stem)"),
    ("config", "char", "", "the resolved spec (YAML): add a measurement to it for the log"),
    ("kind", "char", "", "tracking, hysteresis or identification"),
    ("config_hash", "char [1 x 64]", "", "sha256 of the resolved spec (msmctl's run identity)"),
    (
        "set_sha256",
        "char [1 x 64]",
        "",
        "sha256 of the msmtarget parameter set of this run (default run policy)",
    ),
    ("mode", "char", "", "feedback, feedforward, both, or open (open-loop kinds)"),
    ("mode_code", "[1 x 1]", "1", "the set's mode: 0 open, 1 feedback, 2 feedforward, 3 both"),
    ("fs", "[1 x 1]", "Hz", "sampling rate"),
    ("Ts", "[1 x 1]", "s", "sampling period 1/fs"),
    ("n_samples", "[1 x 1]", "samples", "run length N"),
    ("u_lo", "[1 x 1]", "A", "lower current limit"),
    ("u_hi", "[1 x 1]", "A", "upper current limit"),
    ("current_limits", "[1 x 2]", "A", "[u_lo u_hi]"),
    ("pi.enabled", "[1 x 1]", "1", "tracking: 1 where the mode has feedback"),
    ("pi.kp", "[1 x 1]", "A/m", "tracking: proportional gain (0 without feedback)"),
    ("pi.ki", "[1 x 1]", "A/(m s)", "tracking: integral gain (0 without feedback)"),
    ("pi.Ts", "[1 x 1]", "s", "tracking: the integrator's step"),
    ("pi.ki_Ts", "[1 x 1]", "A/m", "tracking: ki*Ts, the forward-Euler increment per unit error"),
    ("pi.num", "[1 x 2]", "A/m", "tracking: C(z) numerator [kp, ki*Ts - kp] (descending z)"),
    ("pi.den", "[1 x 2]", "1", "tracking: C(z) denominator [1, -1]"),
    ("pi.integ0", "[1 x 1]", "A", "tracking: the integrator's initial value"),
    ("F.A", "[2 x 2]", "1", "tracking: F's discrete state matrix (zero-padded to order 2)"),
    ("F.B", "[2 x 1]", "1", "tracking: F's input vector"),
    ("F.C", "[1 x 2]", "1", "tracking: F's output vector"),
    ("F.D", "[1 x 1]", "1", "tracking: F's feedthrough"),
    ("F.x0", "[2 x 1]", "m", "tracking: F's initial state"),
    ("F.order", "[1 x 1]", "1", "tracking: F's true order n (0: no filter, y = y_meas)"),
    ("F.num", "[1 x n+1]", "1", "tracking: F(z) numerator (descending z), from A(1:n,1:n)..."),
    ("F.den", "[1 x n+1]", "1", "tracking: F(z) denominator (descending z, den(1) = 1)"),
    ("F.filter_hz", "[1 x 1]", "Hz", "tracking: the continuous filter's cut-off (NaN: none)"),
    ("ff.enabled", "[1 x 1]", "1", "tracking: 1 where the mode has feedforward"),
    ("ff.K", "[1 x 1]", "A/(m s)", "tracking: feedforward integral gain (0 without it)"),
    ("ff.substeps", "[1 x 1]", "1", "tracking: sub-steps per sample"),
    ("ff.h", "[1 x 1]", "s", "tracking: sub-step Ts/substeps"),
    ("ff.z0", "[1 x 1]", "A", "tracking: the feedforward integrator's initial value (u_lo)"),
    ("ff.y0", "[1 x 1]", "m", "tracking: the model's output at z0"),
    ("ff.loop_gain", "[1 x 1]", "1", "tracking: K h s_max (NaN without feedforward)"),
    ("ff.stability_limit", "[1 x 1]", "1", "tracking: the discrete stability limit of K h s"),
    ("model.type", "char", "", "tracking: preisach, piecewise, kp or none"),
    (
        "model.mkind",
        "[1 x 1]",
        "1",
        "tracking: the set's model kind (-1 none, 0 relays, 1 fast, 2 piecewise, 3 KP)",
    ),
    ("model.output_units", "char", "", "tracking: the model's output units (m, or 1: unit scale)"),
    ("model.alpha", "[L x 1]", "A", "tracking, Preisach/KP: up thresholds"),
    ("model.beta", "[L x 1]", "A", "tracking, Preisach/KP: down thresholds"),
    ("model.weights", "[L x 1]", "m", "tracking, Preisach/KP: weights (times scale: metres)"),
    ("model.offset", "[1 x 1]", "m", "tracking, Preisach/KP: output offset"),
    ("model.scale", "[1 x 1]", "1", "tracking, Preisach: y = offset + scale sum(w .* relay)"),
    ("model.state0", "[L x 1]", "1", "tracking, Preisach: initial relay states (+-1)"),
    ("model.widths", "[L x 1]", "A", "tracking, KP: operator ramp widths"),
    ("model.rise_u", "[k x 1]", "A", "tracking, piecewise: rising curve's knots"),
    ("model.rise_y", "[k x 1]", "m", "tracking, piecewise: rising curve's levels"),
    ("model.fall_u", "[k x 1]", "A", "tracking, piecewise: falling curve's knots"),
    ("model.fall_y", "[k x 1]", "m", "tracking, piecewise: falling curve's levels"),
    ("model.mpf", "[n_mpf x 1]", "1", "tracking: the set's model float parameters (kernel layout)"),
    ("model.mpi", "[n_mpi x 1]", "1", "tracking: its integer parameters (as double)"),
    ("model.msf", "[n_msf x 1]", "1", "tracking: its initial float state (after z0)"),
    ("model.msi", "[n_msi x 1]", "1", "tracking: its initial integer state (as double)"),
    ("ref.t", "[N x 1]", "s", "tracking: time k/fs"),
    ("ref.r", "[N x 1]", "m", "tracking: the reference"),
    ("ref.tr", "[N x 2]", "s, m", "tracking: [t r], a From Workspace matrix"),
    ("ref.sim.time", "[N x 1]", "s", "tracking: Structure with time: time"),
    ("ref.sim.signals.values", "[N x 1]", "m", "tracking: Structure with time: values"),
    ("ref.sim.signals.dimensions", "[1 x 1]", "1", "tracking: Structure with time: 1"),
    ("excitation.t", "[N x 1]", "s", "open loop: time k/fs"),
    ("excitation.u", "[N x 1]", "A", "open loop: the current to command (within the limits)"),
    ("excitation.tu", "[N x 2]", "s, A", "open loop: [t u], a From Workspace matrix"),
    ("excitation.sim.time", "[N x 1]", "s", "open loop: Structure with time: time"),
    ("excitation.sim.signals.values", "[N x 1]", "A", "open loop: Structure with time: values"),
    ("excitation.sim.signals.dimensions", "[1 x 1]", "1", "open loop: Structure with time: 1"),
)
UNITS = {path: unit for path, _, unit, _ in VARIABLES}


def _col(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).reshape(-1, 1)


def _row(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).reshape(1, -1)


def _scalar(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).reshape(1, 1)


def _timed(t: np.ndarray, v: np.ndarray, name: str) -> dict[str, Any]:
    """The samples as a From Workspace matrix and a Structure with time."""
    return {
        "t": _col(t),
        name: _col(v),
        f"t{name}": np.column_stack([t, v]),
        "sim": {"time": _col(t), "signals": {"values": _col(v), "dimensions": _scalar(1)}},
    }


def _discrete_tf(f) -> tuple[np.ndarray, np.ndarray]:
    """F(z) of the minimal realisation ``A[:n, :n]``... (descending powers of z)."""
    n = int(f.order)
    if n == 0:
        return _row([f.D]), _row([1.0])
    from scipy.signal import ss2tf

    num, den = ss2tf(f.A[:n, :n], f.B[:n].reshape(n, 1), f.C[:n].reshape(1, n), np.array([[f.D]]))
    return _row(num[0]), _row(den)


def _model_struct(controller) -> dict[str, Any]:
    """The feedforward model's parameters (by type) and the set's kernel arrays."""
    if not controller.use_ff:
        return {
            "type": "none",
            "mkind": _scalar(controller.mkind),
            "output_units": "",
            "mpf": _col([]),
            "mpi": _col([]),
            "msf": _col([]),
            "msi": _col([]),
        }
    model = controller.ff.model
    out: dict[str, Any] = {
        "mkind": _scalar(controller.mkind),
        "output_units": getattr(model, "output_units", "m"),
    }
    name = type(model).__name__
    if name == "Preisach":
        out.update(
            type="preisach",
            alpha=_col(model.alpha),
            beta=_col(model.beta),
            weights=_col(model.weights),
            offset=_scalar(model.offset),
            scale=_scalar(model.scale),
            state0=_col(model.state),
        )
    elif name == "KP":
        out.update(
            type="kp",
            alpha=_col(model.alpha),
            beta=_col(model.beta),
            weights=_col(model.weights),
            widths=_col(model.widths),
            offset=_scalar(model.offset),
        )
    elif name == "PiecewiseActuator":
        out.update(
            type="piecewise",
            rise_u=_col(model.rise_u),
            rise_y=_col(model.rise_y),
            fall_u=_col(model.fall_u),
            fall_y=_col(model.fall_y),
        )
    else:  # a model msmctl has no parameter names for: its kernel arrays say it all
        out["type"] = name.lower()
    out.update(
        mpf=_col(controller.mpf),
        mpi=_col(controller.mpi),
        msf=_col(controller.msf),
        msi=_col(controller.msi),
    )
    return out


def _head(
    run: RunConfig, blob: bytes, mode: str, fs: float, n: int, lo: float, hi: float
) -> dict[str, Any]:
    return {
        "name": run.spec.name,
        "label": run.label,
        "config": run.yaml_text,
        "kind": run.spec.kind,
        "config_hash": run.config_hash,
        "set_sha256": set_hash(blob).hex(),
        "mode": mode,
        "mode_code": _scalar(MODES[mode]),
        "fs": _scalar(fs),
        "Ts": _scalar(1.0 / fs),
        "n_samples": _scalar(n),
        "u_lo": _scalar(lo),
        "u_hi": _scalar(hi),
        "current_limits": _row([lo, hi]),
    }


def tracking_parameters(run: RunConfig, shown: str | None = None) -> dict[str, Any]:
    """One tracking run's variables (:data:`VARIABLES`), from the blocks a simulated run
    of it uses."""
    spec = run.spec
    fs, n = spec.sim.fs, spec.sim.n_samples
    r = generate(spec.reference, fs, n, seed=spec.seed, stream=1)
    _, c, info = build_blocks(spec, shown=shown)
    c.reset()  # a fresh run's initial state, as run_tracking starts from
    blob = from_controller(c, r)
    out = _head(run, blob, c.mode, c.fs, n, c.u_lo, c.u_hi)
    kp, ki = (c.pi.kp, c.pi.ki) if c.use_fb else (0.0, 0.0)
    Ts = 1.0 / c.fs  # the loop's Ts (controller_core's), not the PI object's own
    out["pi"] = {
        "enabled": _scalar(c.use_fb),
        "kp": _scalar(kp),
        "ki": _scalar(ki),
        "Ts": _scalar(Ts),
        "ki_Ts": _scalar(ki * Ts),
        "num": _row([kp, ki * Ts - kp]),
        "den": _row([1.0, -1.0]),
        "integ0": _scalar(c.pi_state[0]),
    }
    f = c.sensor.filter
    num, den = _discrete_tf(f)
    fhz = spec.sensor.filter_hz
    out["F"] = {
        "A": np.array(f.A, dtype=np.float64),
        "B": _col(f.B),
        "C": _row(f.C),
        "D": _scalar(f.D),
        "x0": _col(c.fx),
        "order": _scalar(f.order),
        "num": num,
        "den": den,
        "filter_hz": _scalar(np.nan if fhz is None else fhz),
    }
    if c.use_ff:
        ff = c.ff
        out["ff"] = {
            "enabled": _scalar(1),
            "K": _scalar(ff.K),
            "substeps": _scalar(ff.substeps),
            "h": _scalar(ff.h),
            "loop_gain": _scalar(info["ff_loop_gain"]),
        }
    else:
        out["ff"] = {
            "enabled": _scalar(0),
            "K": _scalar(0.0),
            "substeps": _scalar(1),
            "h": _scalar(Ts),
            "loop_gain": _scalar(np.nan),
        }
    out["ff"].update(
        z0=_scalar(c.ff_state[0]),
        y0=_scalar(c.ff_state[1]),
        stability_limit=_scalar(STABILITY_LIMIT),
    )
    out["model"] = _model_struct(c)
    out["ref"] = _timed(time_vector(fs, n), r, "r")
    return out


def open_loop_parameters(run: RunConfig, shown: str | None = None) -> dict[str, Any]:
    """One open-loop run's variables: a hysteresis spec's input, or an identification
    spec's excitation (clamped to ``plant.current_limits``), as the current to command."""
    spec = run.spec
    fs = spec.sim.fs
    if getattr(spec, "measurement", None) is not None:
        raise SpecError(
            "a recorded run has nothing for a target to run", file=shown, key="measurement"
        )
    if spec.kind == "hysteresis":
        if spec.input.units != "A":
            raise SpecError(
                f"a target commands a current: expected units 'A', got {spec.input.units!r}",
                file=shown,
                key="input.units",
            )
        lo, hi = RATED_CURRENT
        u = generate(spec.input, fs, spec.sim.n_samples, seed=spec.seed, stream=1)
    else:
        lo, hi = check_current_limits(
            *spec.plant.current_limits, file=shown, key="plant.current_limits"
        )
        u = excitation_input(spec)
    u = np.clip(u, lo, hi)  # what the target applies: the set's limits clamp every command
    blob = open_loop(u, fs=fs, u_lo=lo, u_hi=hi)
    out = _head(run, blob, "open", fs, u.size, lo, hi)
    out["excitation"] = _timed(time_vector(fs, u.size), u, "u")
    return out


def export_parameters(runs: list[RunConfig], shown: str | None = None) -> list[dict[str, Any]]:
    """The variables of every run (see :data:`VARIABLES`), in grid order.

    Raises
    ------
    SpecError
        A run a target cannot be given (a recorded run, a unit-scale input).
    """
    out = []
    for run in runs:
        if run.spec.kind == "tracking":
            if getattr(run.spec, "measurement", None) is not None:
                raise SpecError(
                    "a recorded run has nothing for a target to run", file=shown, key="measurement"
                )
            out.append(tracking_parameters(run, shown))
        else:
            out.append(open_loop_parameters(run, shown))
    return out


def _units_tree(node: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """The ``units`` struct beside each struct: field -> unit (sub-structs recursed)."""
    units: dict[str, Any] = {}
    for k, v in node.items():
        path = f"{prefix}{k}"
        if not isinstance(v, dict | str):  # text has no unit
            units[k] = UNITS.get(path, "1")
    return units


def _with_units(node: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in node.items():
        out[k] = _with_units(v, f"{prefix}{k}.") if isinstance(v, dict) else v
    out["units"] = _units_tree(node, prefix)
    return out


def _file_info(runs: list[dict[str, Any]], spec: str) -> dict[str, Any]:
    return {
        "format": "msmctl-export",
        "version": _scalar(EXPORT_VERSION),
        "spec": spec,
        "n_runs": _scalar(len(runs)),
        "runs": "\n".join(f"run{i + 1} {r['label']}" for i, r in enumerate(runs)),
    }


def _jsonable(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _jsonable(v) for k, v in node.items()}
    if isinstance(node, np.ndarray):
        if node.shape == (1, 1):
            v = float(node[0, 0])
            return v if np.isfinite(v) else None  # strict JSON has no NaN
        if node.ndim == 2 and 1 in node.shape and node.shape != (2, 2):
            return node.reshape(-1).tolist()  # a vector: a flat list
        return node.tolist()
    return node


def _write_mat(path: Path, runs: list[dict[str, Any]], info: dict[str, Any]) -> None:
    import scipy.io

    data = {f"run{i + 1}": _with_units(r) for i, r in enumerate(runs)}
    data["export"] = info
    scipy.io.savemat(
        str(path), data, format="5", oned_as="column", long_field_names=True, do_compression=True
    )


def _write_json(path: Path, runs: list[dict[str, Any]], info: dict[str, Any]) -> None:
    doc = {"export": _jsonable(info), "runs": [_jsonable(_with_units(r)) for r in runs]}
    path.write_text(json.dumps(doc, allow_nan=False, indent=1) + "\n", encoding="utf-8")


def _write_h5(path: Path, runs: list[dict[str, Any]], info: dict[str, Any]) -> None:
    import h5py

    def put(group, node: dict[str, Any], prefix: str) -> None:
        for k, v in node.items():
            if isinstance(v, dict):
                put(group.create_group(k), v, f"{prefix}{k}.")
            elif isinstance(v, str):
                group.attrs[k] = v
            else:
                ds = group.create_dataset(k, data=v)
                ds.attrs["units"] = UNITS.get(f"{prefix}{k}", "")

    with h5py.File(path, "w") as f:
        for k, v in info.items():
            f.attrs[k] = v if isinstance(v, str) else float(np.asarray(v).reshape(-1)[0])
        for i, r in enumerate(runs):
            put(f.create_group(f"run{i + 1}"), r, "")


_WRITERS = {"mat": _write_mat, "json": _write_json, "h5": _write_h5}


def export_format(fmt: str | None, out: Path) -> str:
    """The format to write: ``fmt``, or the one ``out``'s suffix names.

    Raises
    ------
    SpecError
        An unknown format, or a format and a suffix that disagree.
    """
    by_suffix = SUFFIXES.get(out.suffix.lower())
    if fmt is None:
        if by_suffix is None:
            raise SpecError(
                f"{out.name}: cannot tell the format from the suffix; give "
                f"--format {'|'.join(FORMATS)}",
                key="--format",
            )
        return by_suffix
    if fmt not in FORMATS:
        raise SpecError(
            f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}", key="--format"
        )
    if by_suffix is not None and by_suffix != fmt:
        raise SpecError(
            f"{out.name}: the suffix says {by_suffix}, --format says {fmt}", key="--out"
        )
    return fmt


def write_export(runs: list[dict[str, Any]], out: Path, fmt: str, spec: str = "") -> Path:
    """Write the runs' variables to ``out`` in ``fmt``, under a temporary name first.

    Parameters
    ----------
    runs : list of dict
        From :func:`export_parameters`.
    out : pathlib.Path
        The file to write (replaced if it exists).
    fmt : {"mat", "json", "h5"}
    spec : str
        The spec's path, recorded in ``export.spec``.

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    os.close(fd)
    try:
        _WRITERS[fmt](Path(tmp), runs, _file_info(runs, spec))
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def export_spec(
    spec_path: str | os.PathLike,
    sets: list[str] | tuple[str, ...] = (),
    *,
    out: str | os.PathLike,
    fmt: str | None = None,
) -> Path:
    """``msmctl export``: load and check a spec, build every run's variables, write them.

    Parameters
    ----------
    spec_path : path-like
        The spec.
    sets : sequence of str
        ``--set`` overrides.
    out : path-like
        The file to write.
    fmt : {"mat", "json", "h5"}, optional
        Default: from ``out``'s suffix.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    SpecError
        Bad input (the spec, the format, a run a target cannot be given); nothing written.
    """
    from msmctl.runner.execute import prepare

    out = Path(out)
    fmt = export_format(fmt, out)
    if not out.parent.is_dir():
        raise SpecError(f"{out.parent}: no such directory", key="--out")
    shown = str(spec_path)
    runs = prepare(spec_path, sets)
    return write_export(export_parameters(runs, shown), out, fmt, shown)
