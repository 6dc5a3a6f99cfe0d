"""Report figures (SI in the files, mm or um on the axes).

Drawn with matplotlib's object API only (:class:`matplotlib.figure.Figure`, saved through
the Agg PNG writer): no ``matplotlib.use`` and no pyplot figure, so a caller's backend (a
notebook's inline backend, say) and pyplot's figure list are left alone (python-control,
used for the Bode plots' frequency responses, imports pyplot; nothing here calls it).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from msmctl.build import build_model
from msmctl.report.canvas import _curves, _figure, _save, thin
from msmctl.report.runs import Run, _get, _k_outcomes, _safe, mean_slope, run_k, run_mode
from msmctl.report.tables import TECHNIQUES
from msmctl.runner.execute import RunOutcome
from msmctl.runner.ksweep import K_KEY, _group_text
from msmctl.spec import grid_label, validate_spec
from msmctl.store import model_class
from msmctl.thesis import ACTUATOR_DELAY_S, ACTUATOR_DEN, ACTUATOR_NUM

if TYPE_CHECKING:
    from msmctl.report.render import FigureTask, Rendered


def plot_density(true_model, identified, path: str) -> None:
    """Heat maps of true and identified weights on the Preisach plane (alpha vs beta, A).

    Parameters
    ----------
    true_model, identified : Preisach
        Models with ``alpha``, ``beta`` and ``weights`` (and optionally ``scale``).
    path : str
        PNG file to write (atomically).
    """
    fig = _figure((9, 4))
    axes = fig.subplots(1, 2)
    wt = np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
    wi = np.asarray(identified.weights) * float(getattr(identified, "scale", 1.0))
    vmax = float(max(wt.max(), wi.max()))
    for ax, m, w, title in (
        (axes[0], true_model, wt, "true"),
        (axes[1], identified, wi, "identified"),
    ):
        sc = ax.scatter(m.beta, m.alpha, c=w, s=30, marker="s", cmap="viridis", vmin=0, vmax=vmax)
        ax.set_xlabel("beta (A)")
        ax.set_ylabel("alpha (A)")
        ax.set_title(f"{title} weights")
        ax.set_aspect("equal")
    fig.colorbar(sc, ax=axes, label="weight (output units)")
    _save(fig, path)


def plot_diff_error(diff_error: np.ndarray, fs: float, path: str, title: str = "") -> None:
    """|e(k)| over time on a log scale (zeros shown at 1e-10, as in the thesis).

    Parameters
    ----------
    diff_error : numpy.ndarray
        Differential error per sample (output units).
    fs : float
        Sampling rate (Hz).
    path : str
        PNG file to write (atomically).
    title : str
        Axes title (default: the quantity's name).
    """
    t = np.arange(diff_error.size) / fs
    fig = _figure((7, 3.5))
    ax = fig.add_subplot()
    ax.semilogy(*thin(fig, t, np.maximum(np.abs(diff_error), 1e-10)), lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|differential error| (output units)")
    ax.set_title(title or "Differential error e(k) of the online identifier", fontsize="small")
    _save(fig, path)


def plot_loops(
    u: np.ndarray,
    y_data: np.ndarray,
    y_model: np.ndarray,
    path: str,
    units: str = "m",
    data_label: str = "data",
    title: str = "",
) -> None:
    """Model vs data hysteresis loops (output against input current).

    Parameters
    ----------
    u : numpy.ndarray
        Input current (A).
    y_data, y_model : numpy.ndarray
        Measured (or true) and model output, in ``units``.
    path : str
        PNG file to write (atomically).
    units : str
        Output units; ``"m"`` is drawn in um.
    data_label : str
        Legend entry of ``y_data``.
    title : str
        Axes title (default: "Hysteresis loops: model and data").
    """
    k = 1e6 if units == "m" else 1.0
    lab = "um" if units == "m" else units
    fig = _figure((5, 4))
    ax = fig.add_subplot()
    ax.plot(u, y_data * k, lw=0.8, label=data_label)
    ax.plot(u, y_model * k, lw=0.8, ls="--", label="model")
    ax.set_xlabel("coil current (A)")
    ax.set_ylabel(f"output ({lab})")
    ax.set_title(title or "Hysteresis loops: model and data", fontsize="small")
    ax.legend()
    _save(fig, path)


def plot_mse_vs_k(
    outcomes: Iterable[RunOutcome], path: str | os.PathLike, metric: str = "mse_m2", title: str = ""
) -> Path | None:
    """Plot ``metric`` (m^2) against K, log axes, one line per group of other params.

    Parameters
    ----------
    outcomes : iterable of RunOutcome
        Runs with ``params`` (K under ``controller.feedforward.K``) and ``metrics``.
    path : str or os.PathLike
        PNG file to write (atomically).
    metric : str
        Metric to plot (positive values only).
    title : str
        Axes title; a default one when empty.

    Returns
    -------
    pathlib.Path or None
        ``path``, or None (and nothing written) when no run has a finite ``metric``.
    """
    series: dict[str, list[tuple[float, float]]] = {}
    limits: set[float] = set()
    for r in outcomes:
        value = r.metrics.get(metric)
        gain, lim = r.metrics.get("ff_loop_gain"), r.metrics.get("ff_stability_limit")
        if (
            K_KEY in r.params
            and isinstance(gain, int | float)
            and gain > 0
            and isinstance(lim, int | float)
        ):
            # K at which K h s_max reaches the discrete feedforward's limit (2)
            limits.add(float(f"{float(r.params[K_KEY]) * lim / gain:.6g}"))
        if (
            K_KEY not in r.params
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or value <= 0
        ):
            continue
        group = {k: v for k, v in r.params.items() if k != K_KEY}
        series.setdefault(_group_text(group), []).append((float(r.params[K_KEY]), float(value)))
    if not series:
        return None
    fig = _figure((6.4, 4.2))
    ax = fig.add_subplot()
    for label, points in series.items():
        points.sort()
        ax.loglog([p[0] for p in points], [p[1] for p in points], "o-", label=label)
    for i, k_lim in enumerate(sorted(limits)[:3]):
        ax.axvline(
            k_lim,
            color="k",
            lw=0.8,
            ls="--",
            label=f"K h s$_{{max}}$ = 2 at K = {k_lim:.3g} (nominal stability limit)"
            if i == 0
            else None,
        )
    ax.set_xlabel("feedforward integral gain K [A/(m s)]")
    ax.set_ylabel("mean square error [m$^2$]")
    ax.set_title(title or "MSE against the feedforward gain K")
    ax.grid(True, which="both", alpha=0.3)
    if limits or len(series) > 1 or next(iter(series)) != "all runs":
        ax.legend(fontsize="small")
    return _save(fig, path, dpi=110)


#: figures per experiment at most (a large sweep would otherwise write hundreds)
MAX_FIGURES_PER_EXPERIMENT = 12


def _scaled(values: np.ndarray, units: str) -> tuple[np.ndarray, str]:
    """Displacements in mm or um for figures (SI stays in the files)."""
    if units != "m" or not values.size:
        return values, units
    peak = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 0.0
    return (values * 1e6, "um") if peak < 1e-4 else (values * 1e3, "mm")


def hysteresis_figure(name: str, runs: Sequence[Run], path: Path) -> Path | None:
    """u against y for the runs of one experiment (overlaid)."""
    usable = [r for r in runs if "u" in r.signals and "y" in r.signals][:8]
    if not usable:
        return None
    fig = _figure((6.0, 4.5))
    ax = fig.add_subplot()
    for r in usable:
        u, (y, yu) = r.signals["u"][0], r.signals["y"]
        ys, yunits = _scaled(y, yu)
        ax.plot(u[: ys.size], ys, lw=0.8, label=_label(r))
    ax.set_xlabel(f"input u [{usable[0].signals['u'][1]}]")
    ax.set_ylabel(f"output y [{yunits or '1'}]")
    ax.set_title(f"{name}: hysteresis loops")
    ax.grid(True, alpha=0.3)
    if len(usable) > 1:
        ax.legend(fontsize="x-small")
    return _save(fig, path)


def _label(r: Run) -> str:

    return grid_label(r.params) if r.params else r.path.stem


def tracking_figure(r: Run, path: Path) -> Path | None:
    """Reference, displacement and error against time for one tracking run."""
    if "t" not in r.signals or "r" not in r.signals:
        return None
    out = "x" if "x" in r.signals else ("y_meas" if "y_meas" in r.signals else None)
    if out is None:
        return None
    t = r.signals["t"][0]
    ref, y = r.signals["r"][0], r.signals[out][0]
    n = min(t.size, ref.size, y.size)
    scale, units = (1e3, "mm")
    err = ref[:n] - y[:n]
    fig = _figure((7.0, 5.0))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.plot(*thin(fig, t[:n], ref[:n] * scale), label="reference r", lw=0.9)
    a1.plot(*thin(fig, t[:n], y[:n] * scale), label=f"displacement {out}", lw=0.9)
    a1.set_ylabel(f"position [{units}]")
    a1.legend(fontsize="small")
    a1.grid(True, alpha=0.3)
    # long grid labels: a smaller title, wrapped inside the figure rather than cut off
    a1.set_title(
        f"{r.name}: {_label(r)} ({TECHNIQUES.get(run_mode(r) or '', '')})",
        fontsize="medium",
        wrap=True,
    )
    a2.plot(*thin(fig, t[:n], err * 1e6), lw=0.8, color="C3")
    a2.set_ylabel("error r - x [um]")
    a2.set_xlabel("time [s]")
    a2.grid(True, alpha=0.3)
    return _save(fig, path)


def density_figure(r: Run, path: Path) -> Path | None:
    """The Preisach plane: each relay at (beta, alpha) coloured by its weight."""
    if r.model_class != "Preisach" or r.model_arrays is None:
        return None
    data, attrs = r.model_arrays
    if not all(k in data for k in ("alpha", "beta")):
        return None
    w = next((data[k] for k in ("weights", "mu", "w") if k in data), None)
    if w is None:
        return None
    fig = _figure((5.2, 4.5))
    ax = fig.add_subplot()
    sc = ax.scatter(
        data["beta"],
        data["alpha"],
        c=w,
        s=max(4, 4000 // max(w.size, 1)),
        marker="s",
        cmap="viridis",
    )
    fig.colorbar(sc, ax=ax, label="relay weight [output units]")
    ax.set_xlabel("switch-off threshold beta [A]")
    ax.set_ylabel("switch-on threshold alpha [A]")
    ax.set_title(f"{r.name}: Preisach density ({w.size} relays)")
    return _save(fig, path)


def bode_figures(runs: Sequence[Run], fig_dir: Path) -> list[Path]:
    """Bode plots of G, F, L = RGF and Z = RG/(1+L), and of B(jw) = jw/(jw + K A) (eq. 3.8).

    The loop is taken from the tracking runs' stored configs (first run of each distinct
    plant, filter and PI); without tracking runs, the thesis's loop (Table 3.x values).
    Drawn here, in order (:func:`bode_tasks` gives the same figures as tasks).
    """
    from msmctl.report.render import render

    return render(bode_tasks(runs, fig_dir), workers=1).figures


def bode_tasks(runs: Sequence[Run], fig_dir: Path) -> list[FigureTask]:
    """The figures of :func:`bode_figures`, one task each (from configs and metrics)."""
    from msmctl.report.render import FigureTask

    loops: dict[str, dict[str, Any]] = {}
    sloped: list[Run] = []
    ks: set[float] = set()
    for r in runs:
        if r.kind != "tracking":
            continue
        dyn = _get(r.config, "plant.dynamics") or {}
        fhz = _get(r.config, "sensor.filter_hz")
        kp, ki = r.metrics.get("pi_kp"), r.metrics.get("pi_ki")
        if isinstance(kp, int | float) and isinstance(ki, int | float):
            key = repr((dyn.get("num"), dyn.get("den"), dyn.get("delay"), fhz, kp, ki))
            loops.setdefault(
                key,
                {
                    "num": dyn.get("num", ACTUATOR_NUM),
                    "den": dyn.get("den", ACTUATOR_DEN),
                    "delay": dyn.get("delay", ACTUATOR_DELAY_S),
                    "filter_hz": fhz,
                    "kp": kp,
                    "ki": ki,
                    "name": r.name,
                },
            )
        if r.model_class is not None and r.model_arrays is not None:
            sloped.append(r)
        k = run_k(r)
        if k is not None:
            ks.add(k)
    if not loops:
        loops["thesis"] = {
            "num": ACTUATOR_NUM,
            "den": ACTUATOR_DEN,
            "delay": ACTUATOR_DELAY_S,
            "filter_hz": 10.0,
            "kp": 11279.0,
            "ki": 306138.0,
            "name": "thesis loop (eq. 3.3)",
        }
    tasks = []
    for i, loop in enumerate(list(loops.values())[:4]):
        path = fig_dir / f"bode_loop_{i + 1}.png"
        # python-control's import and 3000 frequencies: the dearest figure
        tasks.append(FigureTask(path, _bode_loop_figure, (loop, path), cost=8.0))
    path = fig_dir / "bode_feedforward_sensitivity.png"
    tasks.append(
        FigureTask(
            path, feedforward_sensitivity_figure, (sloped, sorted(ks)[:4] or [1e5, 1e6, 1e7], path)
        )
    )
    return tasks


def feedforward_sensitivity_figure(
    runs: Sequence[Run], k_list: Sequence[float], path: Path
) -> Path:
    """|B(jw)| = |jw / (jw + K A)| (eq. 3.8), a high-pass with its corner at K A rad/s, per
    K, for A = 1 and for the median of the runs' models' mean slopes (:func:`mean_slope`).
    """
    slopes = [a for r in runs if (a := mean_slope(r)) is not None]
    a_model = float(np.median(slopes)) if slopes else None
    wb = np.logspace(-2, 8, 600)
    fig = _figure((7.0, 4.2))
    ax = fig.add_subplot()
    for k in k_list:
        for a, style, text in ((1.0, "-", "A = 1"), (a_model, "--", None)):
            if a is None:
                continue
            label = f"K = {k:.0e}, " + (text or f"A = {a:.3g} (model mean slope)")
            b = 1j * wb / (1j * wb + k * a)
            ax.loglog(wb, np.abs(b), style, label=label)
    ax.set_xlabel("angular frequency w [rad/s]")
    ax.set_ylabel("|B(jw)| [1]")
    ax.set_title(
        "Feedforward sensitivity B(jw) = jw/(jw + K A), eq. 3.8 (K in A/(m s), A in m/A)",
        fontsize="small",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="x-small")
    return _save(fig, path)


def _bode_loop_figure(loop: dict[str, Any], path: Path) -> Path:
    """G, F, the open loop L = R G F and Z = R G / (1 + L), each on its own magnitude and
    phase axes (frequency responses by python-control, the delay as e^{-j w tau}); the
    gain crossover with its phase margin and the phase crossover with its gain margin
    marked on L (:func:`msmctl.design.loop_margins`, the numbers the runs store)."""
    import control

    from msmctl.design import loop_margins

    w = np.logspace(-1, 3.5, 3000)  # past G's corner; beyond, the delay's phase only
    G = control.tf(loop["num"], loop["den"])
    wg = 2 * np.pi * loop["filter_hz"] if loop["filter_hz"] else None
    F = control.tf([1.0], [1 / wg**2, 2 / wg, 1.0]) if wg else control.tf([1.0], [1.0])
    R = control.tf([loop["kp"], loop["ki"]], [1.0, 0.0])
    delay = np.exp(-1j * w * loop["delay"])

    def response(sys) -> np.ndarray:
        return control.frequency_response(sys, w).frdata[0, 0]

    g, f, rr = response(G) * delay, response(F), response(R)
    L = rr * g * f
    Z = rr * g / (1 + L)
    wc, pm, gm = loop_margins(
        lambda x: np.interp(x, w, L.real) + 1j * np.interp(x, w, L.imag), 31.4
    )
    fig = _figure((9.0, 9.0))
    axes = fig.subplots(4, 2, sharex=True)
    rows = (("G [m/A]", g), ("F [1]", f), ("L = R G F [1]", L), ("Z = R G / (1 + L) [1]", Z))
    for (label, resp), (am, ap) in zip(rows, axes, strict=True):
        am.semilogx(w, 20 * np.log10(np.abs(resp)), lw=1.0)
        ap.semilogx(w, np.degrees(np.unwrap(np.angle(resp))), lw=1.0)
        am.set_ylabel(f"|{label.split(' [')[0]}| [dB]", fontsize="small")
        ap.set_ylabel(f"phase {label.split(' [')[0].split(' =')[0]} [deg]", fontsize="small")
        am.set_title(label, fontsize="small")
        for a in (am, ap):
            a.grid(True, which="both", alpha=0.3)
    am, ap = axes[2]
    phase = np.degrees(np.unwrap(np.angle(L)))
    if math.isfinite(wc):
        am.axhline(0.0, color="k", lw=0.6)
        for a in (am, ap):
            a.axvline(wc, color="C3", lw=0.8, ls="--")
        ap.text(
            0.02,
            0.08,
            f"phase margin {pm:.1f} deg at {wc:.3g} rad/s (dashed)",
            transform=ap.transAxes,
            fontsize="x-small",
            color="C3",
        )
    below = np.flatnonzero(phase <= -180.0)
    if below.size and math.isfinite(gm):
        w180 = float(w[below[0]])
        ap.axhline(-180.0, color="k", lw=0.6)
        for a in (am, ap):
            a.axvline(w180, color="C2", lw=0.8, ls=":")
        am.text(
            0.02,
            0.08,
            f"gain margin {gm:.1f} dB at {w180:.3g} rad/s (dotted)",
            transform=am.transAxes,
            fontsize="x-small",
            color="C2",
        )
    for a in axes[-1]:
        a.set_xlabel("angular frequency w [rad/s]")
    fig.suptitle(
        f"Bode: {loop['name']} (R = {loop['kp']:.5g} + {loop['ki']:.5g}/s, "
        f"delay {loop['delay'] * 1e3:g} ms)",
        fontsize="medium",
    )
    return _save(fig, path)


def identification_figures(r: Run, fdir: Path, stem: str) -> list[Path]:
    """For an identification run: model vs data loops, the differential error over time
    (log scale) and, where the true model is a Preisach model (rebuilt from the stored
    config, seed included), true against identified density on the Preisach plane.
    Drawn here, in order (:func:`identification_tasks` gives them as tasks)."""
    from msmctl.report.render import render

    return render(identification_tasks(r, fdir, stem), workers=1).figures


def identification_tasks(r: Run, fdir: Path, stem: str) -> list[FigureTask]:
    """The figures of :func:`identification_figures`, one task each."""
    from msmctl.report.render import FigureTask

    tasks = []
    for prefix, func in (
        ("ident_loops", ident_loops_figure),
        ("ident_diff_error", ident_diff_error_figure),
        ("ident_density", ident_density_figure),
    ):
        path = fdir / f"{prefix}_{stem}.png"
        tasks.append(FigureTask(path, func, (r, path)))
    return tasks


def ident_loops_figure(r: Run, path: Path) -> Path | None:
    """An identification run's model against its data, output against input: against
    the true H(u) in simulation, through G, delay and F against a measurement."""
    sig = r.signals
    if {"u", "x_h", "y_model"} <= sig.keys():
        plot_loops(
            sig["u"][0],
            sig["x_h"][0],
            sig["y_model"][0],
            str(path),
            units=sig["x_h"][1],
            data_label="true H(u)",
            title=f"{r.name}: identified model against the true H(u)",
        )
        return path
    if {"u", "y", "y_path"} <= sig.keys():  # measured data: the model through the path
        plot_loops(
            sig["u"][0],
            sig["y"][0],
            sig["y_path"][0],
            str(path),
            units="m",
            data_label="measurement",
            title=f"{r.name}: identified model through G, delay and F against the measurement",
        )
        return path
    return None


def ident_diff_error_figure(r: Run, path: Path) -> Path | None:
    """An identification run's differential error over time (log scale)."""
    if "diff_error" not in r.signals or "t" not in r.signals:
        return None
    t = r.signals["t"][0]
    if t.size < 2:
        return None
    plot_diff_error(
        r.signals["diff_error"][0],
        1.0 / (t[1] - t[0]),
        str(path),
        title=f"{r.name}: differential error e(k) of the online identifier",
    )
    return path


def ident_density_figure(r: Run, path: Path) -> Path | None:
    """True against identified density on the Preisach plane, where the true model is a
    Preisach model (rebuilt from the stored config, seed included)."""
    if r.model_class != "Preisach" or (r.config.get("model") or {}).get("type") != "preisach":
        return None
    spec = validate_spec(r.config, str(r.path))
    true = build_model(spec.model, seed=spec.seed)
    identified = model_class("Preisach").from_arrays(*r.model_arrays)
    plot_density(true, identified, str(path))
    return path


def figure_tasks(runs: Sequence[Run], fdir: Path) -> list[FigureTask]:
    """Every figure of the report, one task each, in the report's order: the thesis's
    figures, then per experiment its loops, per-run figures (in ``fdir/runs``), MSE
    against K and densities, then the Bode plots. Planned from the runs' configs,
    metrics and signal names: no signal is read."""
    from msmctl.report.render import FigureTask

    by_name: dict[str, list[Run]] = {}
    for r in runs:
        by_name.setdefault(r.name or "unnamed", []).append(r)
    rdir = fdir / "runs"
    tasks = thesis_tasks(runs, fdir)
    for name, group in by_name.items():
        safe = _safe(name)
        if any(r.kind == "hysteresis" for r in group):
            path = fdir / f"loops_{safe}.png"
            tasks.append(
                FigureTask(
                    path,
                    hysteresis_figure,
                    (name, [r for r in group if r.kind == "hysteresis"], path),
                )
            )
        # one figure per run: in a subfolder, the thesis-named figures come first
        tracking = [r for r in group if "r" in r.signals]
        for r in tracking[:MAX_FIGURES_PER_EXPERIMENT]:
            path = rdir / f"tracking_{safe}_{_safe(r.path.stem)}.png"
            tasks.append(FigureTask(path, tracking_figure, (r, path)))
        ident = [r for r in group if r.kind == "identification"]
        for r in ident[:MAX_FIGURES_PER_EXPERIMENT]:
            tasks += identification_tasks(r, rdir, f"{safe}_{_safe(r.path.stem)}")
        outcomes = _k_outcomes(group)
        if len({o.params.get("controller.feedforward.K") for o in outcomes}) > 1:
            path = fdir / f"mse_vs_k_{safe}.png"
            tasks.append(FigureTask(path, plot_mse_vs_k, (outcomes, path, "mse_m2", name)))
        seen: set[bytes] = set()
        for r in group:
            if r.model_class == "Preisach" and r.model_arrays is not None and len(seen) < 4:
                key = b"".join(np.asarray(v).tobytes() for v in r.model_arrays[0].values())
                if key not in seen:
                    seen.add(key)
                    path = fdir / f"density_{safe}_{len(seen)}.png"
                    tasks.append(FigureTask(path, density_figure, (r, path)))
    return tasks + bode_tasks(runs, fdir)


def _figures(
    runs: Sequence[Run], fdir: Path, problems: list[str], workers: int | None = None
) -> Rendered:
    """Draw the report's figures (:func:`figure_tasks`) in ``workers`` processes, each
    only where its inputs changed (:func:`msmctl.report.render.render`)."""
    from msmctl.report.render import Rendered, render

    (fdir / "runs").mkdir(exist_ok=True)
    try:
        tasks = figure_tasks(runs, fdir)
    except Exception as exc:  # a figure must not cost the tables
        problems.append(f"figures: {type(exc).__name__}: {exc}")
        return Rendered([], 0, 0)
    return render(tasks, workers, problems)


# --------------------------------------------------------------------------- thesis figures
#: thesis figure -> (experiment, which runs, what the curves are, title); ``select`` is a
#: reference text or a controller mode, ``by`` the curves' parameter (technique or K)
THESIS_FIGURES: tuple[tuple[str, str, str | None, str, str], ...] = (
    (
        "fig5_3",
        "table5_1_adaptive",
        "fixed",
        "K",
        "Fig. 5.3: adaptive control, effect of the gain K (identified model, then fixed)",
    ),
    (
        "fig5_5",
        "table5_2_tuning",
        "feedforward",
        "K",
        "Fig. 5.5: tuning, feedforward alone against K",
    ),
    (
        "fig5_6",
        "table5_2_tuning",
        "both",
        "K",
        "Fig. 5.6: tuning, feedback + feedforward against K",
    ),
    (
        "fig5_7a",
        "table5_3_tracking",
        "Sinusoidal 0.22 mm",
        "technique",
        "Fig. 5.7a: sinusoidal reference, 0.22 mm",
    ),
    (
        "fig5_7b",
        "table5_3_tracking",
        "Sinusoidal 0.1 mm",
        "technique",
        "Fig. 5.7b: sinusoidal reference, 0.1 mm",
    ),
    ("fig5_8", "fig5_8_slope", "Slope 0.2 mm", "technique", "Fig. 5.8: slope reference, 0.2 mm"),
    ("fig5_9a", "fig5_9_steps", "Step 0.2 mm", "technique", "Fig. 5.9a: step reference, 0.2 mm"),
    ("fig5_9b", "fig5_9_steps", "Step 0.1 mm", "technique", "Fig. 5.9b: step reference, 0.1 mm"),
)

#: the thesis figures of :data:`THESIS_FIGURES` drawn zoomed, the tracking K apart from
#: the rail-to-rail ones (:func:`msmctl.report.figures_thesis.k_sweep_figure`)
ZOOMED_FIGURES = frozenset({"fig5_3", "fig5_5"})


def composite_figure(title: str, curves: Sequence[tuple[str, Run]], path: Path) -> Path | None:
    """The thesis's layout: the reference and each curve's displacement overlaid (mm, or
    µm below 0.1 mm), the MSE window shaded, and the coil current below (A)."""
    data = [(label, r, c) for label, r in curves if (c := _curves(r)) is not None]
    if not data:
        return None
    peak = max(float(np.nanmax(np.abs(c[1]))) for _, _, c in data)
    scale, unit = (1e3, "mm") if peak >= 1e-4 else (1e6, "µm")
    fig = _figure((7.5, 5.5))
    a1, a2 = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    t0, ref0 = data[0][2][0], data[0][2][1]
    a1.plot(*thin(fig, t0, ref0 * scale), color="k", lw=1.1, ls="--", label="reference", zorder=20)
    # the last curve (the highest K, often a rail-to-rail oscillation) drawn first, at the
    # back, so it does not hide the others
    for i in reversed(range(len(data))):
        label, _r, (t, _ref, x, u) = data[i]
        a1.plot(
            *thin(fig, t, x * scale), lw=0.9, color=f"C{i}", label=label, zorder=2 + len(data) - i
        )
        a2.plot(*thin(fig, t, u), lw=0.7, color=f"C{i}", zorder=2 + len(data) - i)
    w = _get(data[0][1].config, "window", "control.window")
    if isinstance(w, list | tuple) and len(w) == 2:
        for a in (a1, a2):
            a.axvspan(w[0], w[1], color="0.85", zorder=0, label="MSE window" if a is a1 else None)
    a1.set_ylabel(f"displacement [{unit}]")
    a2.set_ylabel("coil current [A]")
    a2.set_xlabel("time [s]")
    fig.suptitle(title, fontsize="medium")
    handles, labels = a1.get_legend_handles_labels()
    order = sorted(
        range(len(labels)),
        key=lambda j: (labels[j] != "reference", labels[j] == "MSE window", -j if j else 0),
    )
    # above the axes, in one or two rows: inside them it covered the curves
    a1.legend(
        [handles[j] for j in order],
        [labels[j] for j in order],
        fontsize="small",
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncol=min(len(labels), 3),
        frameon=False,
    )
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    return _save(fig, path, dpi=110)


def thesis_figures(runs: Sequence[Run], fdir: Path) -> list[Path]:
    """One figure per thesis figure, named after it (``fig5_7a.png``): those drawn in their
    own layouts (Figs. 2.11-2.12, 3.2, 3.10-3.12, 5.4:
    :func:`msmctl.report.figures_thesis.own_layout_figures`), then the composites of
    chapter 5 (:data:`THESIS_FIGURES`); an experiment with several resolved configs gets one
    per config (``fig5_7a.png``, ``fig5_7a_2.png``, ...), never two configs in one figure.
    Drawn here, in order (:func:`thesis_tasks` gives them as tasks)."""
    from msmctl.report.render import render

    return render(thesis_tasks(runs, fdir), workers=1).figures


def thesis_tasks(runs: Sequence[Run], fdir: Path) -> list[FigureTask]:
    """The figures of :func:`thesis_figures`, one task each."""
    from msmctl.report.figures_thesis import k_sweep_figure, own_layout_tasks
    from msmctl.report.render import FigureTask
    from msmctl.report.runs import config_variants, reference_text

    variants = config_variants(runs)
    out = own_layout_tasks(runs, fdir)
    for stem, exp, select, by, title in THESIS_FIGURES:
        groups: dict[str, list[Run]] = {}
        for r in runs:
            if r.name != exp:
                continue
            if select == "fixed" and bool(_get(r.config, "identifier.adaptive")):
                continue
            if select in TECHNIQUES and run_mode(r) != select:
                continue
            if select not in TECHNIQUES and select != "fixed" and reference_text(r) != select:
                continue
            groups.setdefault(variants.get(r.path, ""), []).append(r)
        for i, (variant, group) in enumerate(sorted(groups.items())):
            if by == "K":
                k_div = 1.1e-4 if exp.startswith("table5_1") else 1.0
                group = sorted(group, key=lambda r: run_k(r) or 0.0)
                curves = [
                    (
                        f"K = {(run_k(r) or 0.0) * k_div:.0e}"
                        + (" (thesis K)" if k_div != 1.0 else ""),
                        r,
                    )
                    for r in group
                ]
            else:
                order = list(TECHNIQUES)
                group = sorted(
                    group, key=lambda r: order.index(run_mode(r)) if run_mode(r) in order else 9
                )
                curves = [(TECHNIQUES.get(run_mode(r) or "", "?"), r) for r in group]
            name = f"{stem}.png" if i == 0 else f"{stem}_{i + 1}.png"
            full = title + (f"\n[{variant}]" if variant else "")
            draw = k_sweep_figure if stem in ZOOMED_FIGURES else composite_figure
            out.append(FigureTask(fdir / name, draw, (full, curves, fdir / name)))
    return out
