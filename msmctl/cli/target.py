"""``msmctl target``: run the real-time target emulator in the foreground."""

from __future__ import annotations

import typer

from msmctl.cli._common import fail


def parse_bind(text: str) -> tuple[str, int]:
    """Parse ``HOST:PORT`` (port 0: ephemeral) for ``--bind``."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"--bind: expected HOST:PORT, got {text!r}")
    return host, int(port)



def target(
    bind: str = typer.Option("127.0.0.1:0", help="Address to bind, HOST:PORT (0: ephemeral)."),
    plant: str = typer.Option(
        None, help="Plant to simulate: 'thesis' (default: the staircase actuator + normalised "
        "G + 8 um laser, 2 kHz), a tracking or hysteresis spec file, or 'first-order[:...]'."
    ),
    fault: str = typer.Option(
        None,
        help="Fault injection for tests, e.g. 'drop=0.05,delay=0.001,reorder=0.01,"
        "corrupt=0.01,garbage=0.01,silent_after=1.0,drop_in=0,seed=1'.",
    ),
    runs: int = typer.Option(None, min=1, help="Exit after this many runs (default: until "
                             "Ctrl-C)."),
) -> None:
    """Run the target emulator until Ctrl-C (or --runs runs); prints the bound port."""
    try:
        host, port = parse_bind(bind)
        from msmctl.backends.target import Faults, TargetEmulator
        from msmctl.build import emulator_plant
        from msmctl.resources import resolve_spec_path

        if plant is not None and plant.endswith((".yaml", ".yml")):
            plant = str(resolve_spec_path(plant))
        emu = TargetEmulator((host, port), plant=emulator_plant(plant),
                             faults=Faults.parse(fault))
    except (ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"msmctl target: listening on {host}:{emu.port}", err=True)
    try:
        emu.serve(max_runs=runs)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    for r in emu.runs:
        s = r.stats
        typer.echo(
            f"run {r.run_id}: {r.status}, {r.u.size} samples at {r.fs:g} Hz, "
            f"{s.commands} commands ({s.late_commands} late, {s.out_of_order} out of order), "
            f"{s.malformed} malformed, watchdog {s.watchdog_trips} trips / "
            f"{s.watchdog_periods} periods, {s.overruns} overruns",
            err=True,
        )
