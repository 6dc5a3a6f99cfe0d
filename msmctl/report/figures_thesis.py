"""Thesis figures drawn in their own layouts, one composite each, named after the thesis
figure: Figs. 2.11-2.12 (two Preisach densities and their loops), Fig. 3.2 (the
initialisation pulse train), Figs. 3.10-3.12 (the inversion-free feedforward with K = 1e7),
Fig. 5.4 (the PI in the adaptive loop, with the error it makes visible) and the K sweeps of
Figs. 5.3 and 5.5 (:func:`k_sweep_figure`, whose runs :mod:`msmctl.report.figures` picks).

Each figure reads the runs of one thesis spec (``experiments/thesis/fig2_11_density.yaml``,
``fig3_2_pulses.yaml``, ``fig3_10_inversion.yaml``, ``fig5_4_adaptive_pi.yaml``) by
experiment name; an experiment with several resolved configs (a 3 s and a 1 s run) gets one
figure per config (``fig2_12.png``, ``fig2_12_2.png``, ...), never two configs in one
figure. Signals are SI in the files; the axes show mm or µm as the thesis writes them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from msmctl.report.canvas import (
    RAIL_SHARE,
    ZOOM_PERIODS,
    _curves,
    _figure,
    _save,
    one_per_label,
    rail_share,
    thin,
    zoom_window,
)
from msmctl.report.runs import Run, _get, config_variants, run_mode
from msmctl.report.tables import TECHNIQUES

if TYPE_CHECKING:
    from msmctl.report.render import FigureTask

#: experiment names of the specs these figures read
DENSITY_EXPERIMENT = "fig2_11_density"
PULSE_EXPERIMENT = "fig3_2_pulses"
INVERSION_EXPERIMENT = "fig3_10_inversion"
ADAPTIVE_PI_EXPERIMENT = "fig5_4_adaptive_pi"

#: the most curves one figure overlays
MAX_CURVES = 4


def model_text(block: Any) -> str:
    """A short name for a hysteresis model block of a stored config.

    Parameters
    ----------
    block : dict or Any
        A resolved model block (``type: preisach | piecewise | kp``).

    Returns
    -------
    str
        E.g. ``"Preisach 35x35, random density"``, ``"staircase (App. B.2)"``,
        ``"KP, 3 operators"``; ``"?"`` for anything else.
    """
    if not isinstance(block, dict):
        return "?"
    kind = block.get("type")
    if kind == "preisach":
        if block.get("alpha") is not None:
            return f"Preisach, {len(block['alpha'])} relays"
        n = block.get("n", 35)
        density = block.get("density", "random")
        density = density if isinstance(density, str) else "given"
        return f"Preisach {n}x{n}, {density} density"
    if kind == "piecewise":
        return "staircase (App. B.2)"
    if kind == "kp":
        return f"KP, {len(block.get('alpha') or [])} operators"
    return "?"


def loop_area(u: np.ndarray, y: np.ndarray) -> float:
    """The area of a closed hysteresis loop, the integral of ``y du`` around it.

    Parameters
    ----------
    u, y : numpy.ndarray
        Input (A) and output over whole periods of a periodic input.

    Returns
    -------
    float
        ``-sum((y[k] + y[k+1]) / 2 * (u[k+1] - u[k]))`` (output units times A): the
        trapezoidal integral of y du, negated, so a hysteresis loop (its falling branch
        above its rising one) is positive.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    return float(-np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(u)))


def _scale(peak: float) -> tuple[float, str]:
    """mm from 0.1 mm up, µm below (the thesis's units)."""
    return (1e3, "mm") if peak >= 1e-4 else (1e6, "µm")


def _groups(runs: Sequence[Run], experiment: str) -> list[tuple[str, list[Run]]]:
    """The runs of ``experiment`` that have signals, grouped by resolved config (sorted,
    the variant text "" first)."""
    variants = config_variants(runs)
    groups: dict[str, list[Run]] = {}
    for r in runs:
        if r.name == experiment and r.signals:
            groups.setdefault(variants.get(r.path, ""), []).append(r)
    return sorted(groups.items())


def _sig(r: Run, name: str) -> np.ndarray | None:
    return r.signals[name][0] if name in r.signals else None


def _figure_legend(fig, axes, ncol: int = 3) -> None:
    """One legend for the whole figure, below the axes (inside them it covers the curves,
    above them it covers the titles); each label once."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(
            list(seen.values()),
            list(seen),
            loc="outside lower center",
            ncol=min(len(seen), ncol),
            fontsize="small",
            frameon=False,
        )


# --------------------------------------------------------------------------- Figs. 2.11-2.12
def _density_label(r: Run) -> str:
    density = r.params.get("model.density", _get(r.config, "model.density"))
    if isinstance(density, str):
        return f"{density} density"
    return model_text(r.config.get("model"))


def fig2_11_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 2.11: each run's Preisach density on the plane, side by side (relays at
    (beta, alpha) coloured by their normalised weight, each panel its own colour scale).

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Hysteresis runs of Preisach models (their stored ``model`` arrays are read).
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None (nothing written) when no run holds a Preisach density.
    """
    usable = [
        r
        for r in runs
        if r.model_class == "Preisach"
        and r.model_arrays is not None
        and {"alpha", "beta", "weights"} <= r.model_arrays[0].keys()
    ][:MAX_CURVES]
    if not usable:
        return None
    fig = _figure((4.3 * len(usable) + 0.6, 4.4))
    axes = np.atleast_1d(fig.subplots(1, len(usable)))
    for ax, r in zip(axes, usable, strict=True):
        data = r.model_arrays[0]
        w = np.asarray(data["weights"], dtype=float)
        sc = ax.scatter(
            data["beta"],
            data["alpha"],
            c=w,
            s=max(4, 5000 // max(w.size, 1)),
            marker="s",
            cmap="viridis",
            vmin=0.0,
        )
        fig.colorbar(sc, ax=ax, label="weight μ [1]", shrink=0.85)
        ax.set_xlabel("switch-off threshold β [A]")
        ax.set_ylabel("switch-on threshold α [A]")
        ax.set_title(
            f"{_density_label(r)} ({w.size} relays, weights sum to {w.sum():.3g})", fontsize="small"
        )
        ax.set_aspect("equal")
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


def _last_period(r: Run, n: int) -> slice | None:
    """The samples of the input's last whole period (a periodic input: its ``frequency``)."""
    f, fs = _get(r.config, "input.frequency"), _get(r.config, "sim.fs")
    if not isinstance(f, int | float) or not isinstance(fs, int | float) or f <= 0:
        return None
    per = int(round(fs / f))
    return slice(n - 1 - per, n) if 0 < per < n else None


def fig2_12_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 2.12: the density's effect on the output against time (left) and on the loop's
    shape, output against input (right), the runs overlaid; the legend gives each loop's
    area over the input's last period.

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Hysteresis runs with signals ``t``, ``u``, ``y``.
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    usable = [r for r in runs if {"t", "u", "y"} <= r.signals.keys()][:MAX_CURVES]
    if not usable:
        return None
    fig = _figure((10.0, 4.8))
    a1, a2 = fig.subplots(1, 2)
    units = usable[0].signals["y"][1]
    peak = max(float(np.max(np.abs(_sig(r, "y")))) for r in usable)
    k, unit = (1.0, units or "1") if units != "m" else _scale(peak)
    for i, r in enumerate(usable):
        t, u, y = (_sig(r, n) for n in ("t", "u", "y"))
        n = min(t.size, u.size, y.size)
        label = _density_label(r)
        one = _last_period(r, n)
        if one is not None:
            area_unit = "A" if unit == "1" else f"{unit} A"  # the integral of y du
            label += f" (loop area {loop_area(u[one], y[one]) * k:.3g} {area_unit})"
        a1.plot(*thin(fig, t[:n], y[:n] * k), lw=0.9, color=f"C{i}", label=label)
        a2.plot(u[:n], y[:n] * k, lw=0.9, color=f"C{i}")
    a1.set_xlabel("time [s]")
    a1.set_ylabel(f"output y [{unit}]")
    a1.set_title("output against time", fontsize="small")
    a2.set_xlabel(f"input u [{usable[0].signals['u'][1]}]")
    a2.set_ylabel(f"output y [{unit}]")
    a2.set_title("hysteresis loop: output against input", fontsize="small")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _figure_legend(fig, (a1, a2), ncol=2)
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


# --------------------------------------------------------------------------- Fig. 3.2
def _model_label(r: Run, key: str) -> str:
    return model_text(r.params.get(key) or _get(r.config, key))


def fig3_2_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 3.2: the pulse train (coil current, top) and each model's displacement
    (bottom, mm or µm) against time, the first period shaded (where the thesis's actuator
    shows its "transfer" response).

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Hysteresis runs with signals ``t``, ``u``, ``y`` (y in m).
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    usable = [r for r in runs if {"t", "u", "y"} <= r.signals.keys()][:MAX_CURVES]
    if not usable:
        return None
    fig = _figure((7.5, 5.8))
    a1, a2 = fig.subplots(2, 1, sharex=True, height_ratios=[1, 2])
    yunits = usable[0].signals["y"][1]
    peak = max(float(np.max(np.abs(_sig(r, "y")))) for r in usable)
    k, unit = _scale(peak) if yunits == "m" else (1.0, yunits)
    t0, u0 = _sig(usable[0], "t"), _sig(usable[0], "u")
    n0 = min(t0.size, u0.size)
    a1.plot(*thin(fig, t0[:n0], u0[:n0]), color="k", lw=0.9, label="pulse train")
    for i, r in enumerate(usable):
        t, y = _sig(r, "t"), _sig(r, "y")
        n = min(t.size, y.size)
        a2.plot(
            *thin(fig, t[:n], y[:n] * k),
            lw=1.0 if i == 0 else 1.4,
            color=f"C{i}",
            label=_model_label(r, "model"),
            ls="-" if i == 0 else (0, (4, 3)),
        )
    period = _get(usable[0].config, "input.period")
    if isinstance(period, int | float):
        delay = float(_get(usable[0].config, "input.delay") or 0.0)
        for a in (a1, a2):
            a.axvspan(
                delay,
                delay + float(period),
                color="0.88",
                zorder=0,
                label="first period" if a is a2 else None,
            )
    a1.set_ylabel(f"coil current [{usable[0].signals['u'][1]}]")
    a2.set_ylabel(f"displacement [{unit}]")
    a2.set_xlabel("time [s]")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _figure_legend(fig, (a1, a2), ncol=4)
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


# --------------------------------------------------------------------------- Figs. 3.10-3.12
def _inversion_runs(runs: Sequence[Run]) -> list[Run]:
    """The runs with the feedforward's signals, the smooth models first (drawn on top;
    the staircase's dither, at the back, would hide them)."""
    need = {"t", "r", "u", "u_ff", "x", "y_model"}
    usable = [r for r in runs if need <= r.signals.keys()]
    usable.sort(key=lambda r: (_get(r.config, "plant.hysteresis.type") == "piecewise", str(r.path)))
    return usable[:MAX_CURVES]


def _pos_scale(runs: Sequence[Run]) -> tuple[float, str]:
    return _scale(max(float(np.max(np.abs(_sig(r, "r")))) for r in runs))


def _major_loop(r: Run) -> tuple[np.ndarray, np.ndarray] | None:
    """The feedforward model's major loop, 0 A up to 5 A and back (its stored model, from
    a fresh state): ``(u, H(u))``, or None without a stored model."""
    from msmctl.store import model_class

    if r.model_class is None or r.model_arrays is None:
        return None
    try:
        model = model_class(r.model_class).from_arrays(*r.model_arrays)
    except (ValueError, TypeError, KeyError):
        return None
    lo, hi = (_get(r.config, "plant.current_limits") or [0.0, 5.0])[:2]
    up = np.linspace(float(lo), float(hi), 1001)
    u = np.concatenate([up, up[::-1]])
    return u, np.asarray(model.apply(u), dtype=float)


def _draw_order(i: int, n: int) -> dict[str, Any]:
    """Line style of curve ``i`` of ``n``: the first on top, later ones thinner and paler."""
    return {
        "color": f"C{i}",
        "lw": 1.0 if i == 0 else 0.7,
        "alpha": 1.0 if i == 0 else 0.6,
        "zorder": 3 + n - i,
    }


def fig3_10_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 3.10: (a) the hysteresis to invert, the feedforward model's major loop, and
    (b) the result of the inversion, the feedforward current against the reference, beside
    the inverse of (a)'s loop (its mirror image about the diagonal).

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Tracking runs (feedforward mode) with signals ``r`` and ``u_ff`` and the stored
        feedforward model.
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    usable = _inversion_runs(runs)
    if not usable:
        return None
    k, unit = _pos_scale(usable)
    fig = _figure((10.0, 5.0))
    a1, a2 = fig.subplots(1, 2)
    for i, r in enumerate(usable):
        style = _draw_order(i, len(usable))
        label = _model_label(r, "plant.hysteresis")
        loop = _major_loop(r)
        if loop is not None:
            a1.plot(loop[0], loop[1] * k, label=label, **{**style, "alpha": 1.0})
            a2.plot(
                loop[1] * k,
                loop[0],
                ls=":",
                color="k" if i == 0 else "0.4",
                lw=1.0,
                zorder=20,
                label="inverse of the major loop" if i == 0 else None,
            )
        a2.plot(_sig(r, "r") * k, _sig(r, "u_ff"), **style)
    a1.set_xlabel("coil current u [A]")
    a1.set_ylabel(f"model output H(u) [{unit}]")
    a1.set_title("(a) hysteresis to invert: the model's major loop", fontsize="small")
    a2.set_xlabel(f"reference r [{unit}]")
    a2.set_ylabel("feedforward current u_ff [A]")
    a2.set_title("(b) result of the inversion: u_ff against r", fontsize="small")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _figure_legend(fig, (a1, a2))
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


def fig3_11_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 3.11: (a) the feedforward current generated over time and (b) the displacement
    against the reference, beside the unit-slope line the inversion aims at.

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Tracking runs (feedforward mode) with signals ``t``, ``r``, ``u_ff``, ``x``.
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    usable = _inversion_runs(runs)
    if not usable:
        return None
    k, unit = _pos_scale(usable)
    fig = _figure((10.0, 5.0))
    a1, a2 = fig.subplots(1, 2)
    for i, r in enumerate(usable):
        style = _draw_order(i, len(usable))
        label = _model_label(r, "plant.hysteresis")
        a1.plot(*thin(fig, _sig(r, "t"), _sig(r, "u_ff")), label=label, **style)
        a2.plot(_sig(r, "r") * k, _sig(r, "x") * k, **style)
    ref = _sig(usable[0], "r") * k
    line = np.array([float(np.min(ref)), float(np.max(ref))])
    a2.plot(line, line, color="k", lw=1.0, ls=":", label="x = r (unit slope)", zorder=20)
    a1.set_xlabel("time [s]")
    a1.set_ylabel("feedforward current u_ff [A]")
    a1.set_title("(a) feedforward output generation", fontsize="small")
    a2.set_xlabel(f"reference r [{unit}]")
    a2.set_ylabel(f"displacement x [{unit}]")
    a2.set_title("(b) feedforward validation: output against reference", fontsize="small")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    _figure_legend(fig, (a1, a2))
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


def tracking_error_figure(
    title: str,
    curves: Sequence[tuple[str, Run]],
    path: Path,
    *,
    pi_current: bool = False,
    last_on_top: bool = False,
    ncol: int = 4,
) -> Path | None:
    """Reference and displacements over time (mm), the error r - x (µm) and the coil
    current (A), the MSE window shaded: the layout of Figs. 3.12 and 5.4, where the
    errors are microns and only their own axis shows them.

    Parameters
    ----------
    title : str
        The figure's title.
    curves : sequence of (str, Run)
        Legend label and run: tracking runs, or identification runs with a control phase
        (their ``ctrl_*`` signals).
    path : pathlib.Path
        PNG file to write.
    pi_current : bool
        Show the PI's share of the current, u - u_ff, instead of the total current.
    last_on_top : bool
        Draw the last curve on top (default: the first).
    ncol : int
        Columns of the legend.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    data = [(label, r, c) for label, r in curves if (c := _curves(r)) is not None]
    if not data:
        return None
    k, unit = _scale(max(float(np.nanmax(np.abs(c[1]))) for _, _, c in data))
    fig = _figure((7.5, 7.2))
    a1, a2, a3 = fig.subplots(3, 1, sharex=True, height_ratios=[2, 1.4, 1])
    t0, ref0 = data[0][2][0], data[0][2][1]
    a1.plot(*thin(fig, t0, ref0 * k), color="k", lw=1.1, ls="--", label="reference", zorder=20)
    for i, (label, r, (t, ref, x, u)) in enumerate(data):
        style = _draw_order(len(data) - 1 - i if last_on_top else i, len(data))
        style["color"] = f"C{i}"
        a1.plot(*thin(fig, t, x * k), label=label, **style)
        a2.plot(*thin(fig, t, (ref - x) * 1e6), **style)
        if pi_current:
            u_ff = _sig(r, "ctrl_u_ff" if "ctrl_t" in r.signals else "u_ff")
            u = u - u_ff[: u.size] if u_ff is not None else np.full(u.size, np.nan)
        a3.plot(*thin(fig, t, u), **style)
    w = _get(data[0][1].config, "window", "control.window")
    if isinstance(w, list | tuple) and len(w) == 2:
        for a in (a1, a2, a3):
            a.axvspan(w[0], w[1], color="0.88", zorder=0, label="MSE window" if a is a1 else None)
    a1.set_ylabel(f"displacement [{unit}]")
    a2.set_ylabel("error r - x [µm]")
    a3.set_ylabel("PI current u - u_ff [A]" if pi_current else "coil current [A]")
    a3.set_xlabel("time [s]")
    for a in (a1, a2, a3):
        a.grid(True, alpha=0.3)
    _figure_legend(fig, (a1,), ncol=ncol)
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


def fig3_12_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 3.12: the system under feedforward alone over time, one curve per plant
    (:func:`tracking_error_figure`).

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Tracking runs with signals ``t``, ``r``, ``x``, ``u``.
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    usable = _inversion_runs(runs)
    return tracking_error_figure(
        title, [(_model_label(r, "plant.hysteresis"), r) for r in usable], path
    )


def fig5_4_figure(title: str, runs: Sequence[Run], path: Path) -> Path | None:
    """Fig. 5.4: the adaptive loop's control phase with the feedforward alone and with the
    PI, one curve per technique (:func:`tracking_error_figure`), each label with the RMS
    error over the MSE window, the PI's share of the current in the bottom panel.

    Parameters
    ----------
    title : str
        The figure's title.
    runs : sequence of Run
        Identification runs with a control phase (``ctrl_*`` signals).
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the signals.
    """
    order = list(TECHNIQUES)
    usable = sorted(
        (r for r in runs if "ctrl_t" in r.signals),
        key=lambda r: order.index(run_mode(r)) if run_mode(r) in order else 9,
    )
    curves = []
    for r in usable[:MAX_CURVES]:
        label = TECHNIQUES.get(run_mode(r) or "", "?")
        rmse = r.metrics.get("rmse_m")
        if isinstance(rmse, int | float):
            label += f" (RMS error {rmse * 1e6:.3g} µm in the window)"
        curves.append((label, r))
    return tracking_error_figure(title, curves, path, pi_current=True, last_on_top=True, ncol=2)


# --------------------------------------------------------------------------- Figs. 5.3, 5.5
#: the reference's line in :func:`k_sweep_figure`
_REFERENCE = {"color": "k", "lw": 1.1, "ls": "--", "zorder": 20}


def _k_sweep_rows(data: list) -> tuple[list[tuple[str, list, str]], bool]:
    """The rows of :func:`k_sweep_figure` as (quantity, curves, y label), and whether the
    rows of the curves that are not rail to rail are among them (the first three)."""
    rail = [d for d in data if rail_share(d[1], d[2][0], d[2][3]) > RAIL_SHARE]
    tracking = [d for d in data if d not in rail]
    unit = _scale(max(float(np.nanmax(np.abs(c[1]))) for _, _, c in data))[1]
    rows: list[tuple[str, list, str]] = []
    if tracking:
        rows += [
            ("x", tracking, f"displacement [{unit}]"),
            ("e", tracking, "error r - x [µm]"),
            ("u", tracking, "coil current [A]"),
        ]
    if rail:
        rows.append(("x", rail, f"displacement [{unit}]"))
    return rows, bool(tracking)


def k_sweep_figure(title: str, curves: Sequence[tuple[str, Run]], path: Path) -> Path | None:
    """Figs. 5.3 and 5.5: a K sweep over the whole run (left) and zoomed on the reference's
    last periods (right, :func:`msmctl.report.canvas.zoom_window`), the curves whose coil
    current is rail to rail (:func:`msmctl.report.canvas.rail_share` above
    :data:`msmctl.report.canvas.RAIL_SHARE`) apart from the others.

    Rows: the other curves' displacement with the reference, their error r - x (µm) and
    their coil current; then the rail-to-rail curves' displacement, when there are any.
    The MSE window is shaded; a curve keeps its colour in every panel, the lowest K on top.

    Parameters
    ----------
    title : str
        The figure's title.
    curves : sequence of (str, Run)
        Legend label (the K) and run, lowest K first; the first run of each label is drawn.
    path : pathlib.Path
        PNG file to write.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None when no run has the tracking signals.
    """
    data = one_per_label([(lab, r, c) for lab, r in curves if (c := _curves(r)) is not None])
    if not data:
        return None
    colour = {label: f"C{i}" for i, (label, _r, _c) in enumerate(data)}
    rows, tracks = _k_sweep_rows(data)
    k = _scale(max(float(np.nanmax(np.abs(c[1]))) for _, _, c in data))[0]
    fig = _figure((10.5, 2.3 * len(rows) + 1.4))
    axes = np.atleast_2d(fig.subplots(len(rows), 2, sharex="col", width_ratios=[2.2, 1]))
    t0, ref0 = data[0][2][0], data[0][2][1]
    z0, z1 = zoom_window(data[0][1], t0)
    w = _get(data[0][1].config, "window", "control.window")
    for (kind, group, ylabel), (full, zoom) in zip(rows, axes, strict=True):
        for ax, zoomed in ((full, False), (zoom, True)):
            if kind == "x":
                keep = (t0 >= z0) & (t0 <= z1) if zoomed else slice(None)
                ax.plot(*thin(fig, t0[keep], ref0[keep] * k), label="reference", **_REFERENCE)
            # the lowest K on top, the higher ones thinner and paler (their oscillations
            # are the larger); the zoom draws its own samples only, so thinning keeps them
            for i, (label, _r, (t, ref, x, u)) in enumerate(group):
                keep = (t >= z0) & (t <= z1) if zoomed else slice(None)
                y = {"x": x * k, "e": (ref - x) * 1e6, "u": u}[kind]
                style = {**_draw_order(i, len(group)), "color": colour[label]}
                ax.plot(*thin(fig, t[keep], y[keep]), label=label, **style)
            if isinstance(w, list | tuple) and len(w) == 2:
                # labelled in the zoom, so that the legend lists it after every K
                ax.axvspan(
                    w[0], w[1], color="0.85", zorder=0, label="MSE window" if zoomed else None
                )
            ax.grid(True, alpha=0.3)
        full.axvline(z0, color="0.4", lw=0.8, ls=":", zorder=1)
        full.set_ylabel(ylabel)
        zoom.set_xlim(z0, z1)
    if tracks:
        axes[0][0].set_title(
            "K whose coil current is not rail to rail (dotted: the zoom's start)", fontsize="small"
        )
    if len(rows) in (1, 4):  # a rail-to-rail row, last
        axes[-1][0].set_title(
            f"K with the coil current rail to rail (at a limit over more than "
            f"{RAIL_SHARE:.0%} of the MSE window)",
            fontsize="small",
        )
    axes[0][1].set_title(f"zoom: the last {ZOOM_PERIODS} periods", fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    _figure_legend(fig, [*axes[:, 0], axes[0][1]], ncol=4)
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path, dpi=110)


#: thesis figure -> (experiment, drawing function, title)
Draw = Callable[[str, Sequence[Run], Path], "Path | None"]
OWN_LAYOUT_FIGURES: tuple[tuple[str, str, Draw, str], ...] = (
    (
        "fig2_11",
        DENSITY_EXPERIMENT,
        fig2_11_figure,
        "Fig. 2.11: normalised Preisach densities μ(α, β) on the plane",
    ),
    (
        "fig2_12",
        DENSITY_EXPERIMENT,
        fig2_12_figure,
        "Fig. 2.12: effect of the density on the output and on the loop's shape",
    ),
    (
        "fig3_2",
        PULSE_EXPERIMENT,
        fig3_2_figure,
        "Fig. 3.2: initialisation with a pulse train (the actuator's models)",
    ),
    (
        "fig3_10",
        INVERSION_EXPERIMENT,
        fig3_10_figure,
        "Fig. 3.10: inversion of the hysteresis by the feedforward loop (K = {K})",
    ),
    ("fig3_11", INVERSION_EXPERIMENT, fig3_11_figure, "Fig. 3.11: inside the inversion (K = {K})"),
    (
        "fig3_12",
        INVERSION_EXPERIMENT,
        fig3_12_figure,
        "Fig. 3.12: the system under feedforward alone (K = {K})",
    ),
    (
        "fig5_4",
        ADAPTIVE_PI_EXPERIMENT,
        fig5_4_figure,
        "Fig. 5.4: the adaptive loop (K = 1e3 in thesis units), feedforward alone and with the PI",
    ),
)


def _k_text(group: Sequence[Run]) -> str:
    ks = sorted(
        {
            float(k)
            for r in group
            if isinstance(k := _get(r.config, "controller.feedforward.K"), int | float)
        }
    )
    return ", ".join(f"{k:.0e} A/(m s)" for k in ks) or "?"


def own_layout_figures(runs: Sequence[Run], fdir: Path) -> list[Path]:
    """Write the thesis figures of :data:`OWN_LAYOUT_FIGURES` into ``fdir``.

    Parameters
    ----------
    runs : sequence of Run
        The report's runs; each figure picks its experiment's by name.
    fdir : pathlib.Path
        The figures directory.

    Returns
    -------
    list of pathlib.Path
        The figures written: ``<stem>.png`` per thesis figure, ``<stem>_2.png``, ... for
        an experiment's further resolved configs.
    """
    from msmctl.report.render import render

    return render(own_layout_tasks(runs, fdir), workers=1).figures


def own_layout_tasks(runs: Sequence[Run], fdir: Path) -> list[FigureTask]:
    """The figures of :func:`own_layout_figures`, one task each.

    Parameters
    ----------
    runs : sequence of Run
        The report's runs; each figure picks its experiment's by name.
    fdir : pathlib.Path
        The figures directory.

    Returns
    -------
    list of msmctl.report.render.FigureTask
        One per figure and resolved config, in :data:`OWN_LAYOUT_FIGURES` order.
    """
    from msmctl.report.render import FigureTask

    out: list[FigureTask] = []
    for stem, experiment, draw, title in OWN_LAYOUT_FIGURES:
        for i, (variant, group) in enumerate(_groups(runs, experiment)):
            text = title.format(K=_k_text(group)) if "{K}" in title else title
            text += f"\n[{variant}]" if variant else ""
            name = f"{stem}.png" if i == 0 else f"{stem}_{i + 1}.png"
            # Fig. 3.10 runs the feedforward models (their kernels' first load)
            out.append(
                FigureTask(
                    fdir / name,
                    draw,
                    (text, group, fdir / name),
                    cost=4.0 if draw is fig3_10_figure else 1.0,
                )
            )
    return out
