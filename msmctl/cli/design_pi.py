"""``msmctl design-pi``: PI regulator by Bode synthesis (thesis eq. 3.2), with its margins."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from msmctl.cli._common import fail

_DYNAMICS_KEYS = ("num", "den", "delay", "normalise")


def _as_float(value: Any) -> float | None:
    """A finite float from a YAML number, or from a string such as ``5.439e5`` that YAML 1.1
    reads as text (it wants ``5.439e+5``); None otherwise."""
    if isinstance(value, bool):
        return None
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            return None
    if isinstance(value, (int, float)) and math.isfinite(value):
        return float(value)
    return None


def _number_list(value: Any, shown: str, key: str) -> list[float]:
    from msmctl.errors import SpecError

    out = [_as_float(v) for v in value] if isinstance(value, list) else []
    if not out or any(v is None for v in out):
        raise SpecError(
            f"expected a non-empty list of finite numbers, got {value!r}", file=shown, key=key
        )
    return out


def _block(data: dict, name: str, shown: str, key: str) -> dict:
    from msmctl.errors import SpecError

    value = data.get(name, {})
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise SpecError(f"expected a mapping, got {type(value).__name__}", file=shown, key=key)
    return value


def load_plant_file(path: Path) -> tuple[Any, Any, float]:
    """Read ``(plant_tf, filter_tf, delay)`` from a spec's ``plant.dynamics`` and ``sensor``.

    Includes are resolved as for ``msmctl run``; every other key of the file is ignored.
    Missing keys take the thesis values (G of eq. 2.5, a 2 ms delay, F at 10 Hz);
    ``sensor.filter_hz: null`` means no filter. ``plant.dynamics.normalise`` is accepted
    and ignored: the PI is designed on ``num/den`` as written, as the thesis designs eq. 3.3
    on G for every plant.

    Raises
    ------
    SpecError
        Naming the file and key for unreadable files and bad values.
    """
    import control

    from msmctl.blocks.lti import sensor_filter_tf
    from msmctl.errors import SpecError
    from msmctl.spec import parse_yaml
    from msmctl.spec.compose import compose
    from msmctl.thesis import ACTUATOR_DELAY_S, ACTUATOR_DEN, ACTUATOR_NUM, SENSOR_FILTER_HZ

    shown = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SpecError(f"cannot read file: {reason}", file=shown) from None
    data = parse_yaml(text, shown)
    if not isinstance(data, dict):
        raise SpecError("expected a mapping with a 'plant' block", file=shown)
    data = compose(data, path.resolve().parent, shown)
    if "plant" not in data:
        raise SpecError(
            "missing; expected plant: {dynamics: {num, den, delay}}", file=shown, key="plant"
        )
    dyn = _block(_block(data, "plant", shown, "plant"), "dynamics", shown, "plant.dynamics")
    for k in dyn:
        if k not in _DYNAMICS_KEYS:
            raise SpecError(
                f"unknown key; expected one of {', '.join(_DYNAMICS_KEYS)}",
                file=shown,
                key=f"plant.dynamics.{k}",
            )
    num = _number_list(dyn.get("num", list(ACTUATOR_NUM)), shown, "plant.dynamics.num")
    den = _number_list(dyn.get("den", list(ACTUATOR_DEN)), shown, "plant.dynamics.den")
    if den[0] == 0.0:
        raise SpecError(
            "the leading coefficient must not be 0", file=shown, key="plant.dynamics.den"
        )
    if len(num) > len(den):
        raise SpecError(
            "improper plant: num has a higher order than den", file=shown, key="plant.dynamics.num"
        )
    raw = dyn.get("delay", ACTUATOR_DELAY_S)
    delay = _as_float(raw)
    if delay is None or delay < 0:
        raise SpecError(
            f"expected a time >= 0 s, got {raw!r}", file=shown, key="plant.dynamics.delay"
        )
    sensor = _block(data, "sensor", shown, "sensor")
    raw = sensor.get("filter_hz", SENSOR_FILTER_HZ)
    fhz = _as_float(raw)
    if raw is None:
        ftf = None
    elif fhz is not None and fhz > 0:
        ftf = sensor_filter_tf(fhz)
    else:
        raise SpecError(
            f"expected a positive frequency in Hz or null, got {raw!r}",
            file=shown,
            key="sensor.filter_hz",
        )
    return control.tf(num, den), ftf, delay


def design_pi_command(
    bandwidth: Annotated[
        float, typer.Option("--bandwidth", help="Crossover w_a, rad/s (thesis: 31.4).")
    ] = 31.4,
    phase_margin: Annotated[
        float, typer.Option("--phase-margin", help="Phase margin, degrees (thesis: 80).")
    ] = 80.0,
    plant: Annotated[
        Path | None,
        typer.Option(
            "--plant",
            help="YAML file with plant: "
            "{dynamics: {num, den, delay}} and optionally "
            "sensor: {filter_hz}; other keys ignored.",
        ),
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
    allow_unstable: Annotated[
        bool,
        typer.Option(
            "--allow-unstable",
            help="Print a design whose closed loop is unstable (negative "
            "margins) instead of refusing it.",
        ),
    ] = False,
) -> None:
    """PI regulator R(s) = kp + ki/s by Bode synthesis for L = R G F (thesis eq. 3.2).

    Prints kp, ki and the crossover, phase margin and gain margin measured on the loop
    with its delay. Defaults: the thesis's G (eq. 2.5, 2 ms delay) and F at 10 Hz.
    """
    from msmctl.blocks.lti import actuator_tf, sensor_filter_tf
    from msmctl.design import WARN_PHASE_MARGIN_DEG, design_pi, stability_problem
    from msmctl.errors import SpecError
    from msmctl.thesis import ACTUATOR_DELAY_S, SENSOR_FILTER_HZ

    try:
        if plant is None:
            g, f, delay = actuator_tf(), sensor_filter_tf(SENSOR_FILTER_HZ), ACTUATOR_DELAY_S
        else:  # a shipped spec's plant from any working directory
            from msmctl.resources import resolve_spec_path

            g, f, delay = load_plant_file(resolve_spec_path(plant))
        d = design_pi(g, f, bandwidth=bandwidth, phase_margin_deg=phase_margin, delay=delay)
    except SpecError as exc:
        fail(exc.one_line())
    except ValueError as exc:
        fail(str(exc))
    problem = stability_problem(d.phase_margin_deg, d.gain_margin_db)
    if problem is not None and not allow_unstable:
        fail(
            f"--bandwidth {bandwidth:g}: {problem} (kp = {d.kp:.4g} A/m, ki = {d.ki:.4g} "
            f"A/(m s)); lower --bandwidth, or --allow-unstable to print it anyway"
        )
    if problem is None and d.phase_margin_deg < WARN_PHASE_MARGIN_DEG:
        typer.echo(
            f"msmctl: warning: phase margin {d.phase_margin_deg:.1f} deg is below "
            f"{WARN_PHASE_MARGIN_DEG:g} deg: the loop is poorly damped",
            err=True,
        )
    if json_:
        # inf gain margin (no phase crossover) is not JSON: write null
        doc = {k: (v if math.isfinite(v) else None) for k, v in d.as_dict().items()}
        typer.echo(json.dumps(doc))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="R(s) = kp + ki/s")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_column("unit")
    table.add_row("kp", f"{d.kp:.6g}", "A/m")
    table.add_row("ki", f"{d.ki:.6g}", "A/(m s)")
    table.add_row("crossover", f"{d.crossover_rad_s:.6g}", "rad/s")
    table.add_row("phase margin", f"{d.phase_margin_deg:.4g}", "deg")
    table.add_row("gain margin", f"{d.gain_margin_db:.4g}", "dB")
    Console().print(table)
