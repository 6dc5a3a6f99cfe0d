"""``msmctl target``: run the real-time target emulator in the foreground."""

from __future__ import annotations

from pathlib import Path

import typer

from msmctl.cli._common import fail, os_error_line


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
        "G + 8 um laser, 2 kHz), a tracking, hysteresis or identification spec file, or "
        "'first-order[:...]'."
    ),
    fault: str = typer.Option(
        None,
        help="Fault injection for tests, e.g. 'drop=0.05,delay=0.001,reorder=0.01,"
        "corrupt=0.01,garbage=0.01,silent_after=1.0,drop_in=0,seed=1'.",
    ),
    runs: int = typer.Option(None, min=1, help="Exit after this many runs (default: until "
                             "Ctrl-C)."),
    key_file: str = typer.Option(
        None, "--key-file", help="The key shared with the host; created (owner-only) when "
        "missing. Default: $MSMCTL_KEY_FILE or ~/.config/msmctl/target.key."),
    max_duration: float = typer.Option(
        3600.0, "--max-duration", min=0.001, max=3600.0,
        help="Longest run accepted (s): the target holds its records in memory."),
) -> None:
    """Run the target emulator until Ctrl-C (or --runs runs); prints the bound port.

    One line per event goes to stderr: each START with its sender and the current range
    applied, refusals, BUSY answers, the first MAC failure per sender, watchdog trips,
    and each run's end with its counters.
    """
    try:
        host, port = parse_bind(bind)
        from msmctl.backends import protocol as proto
        from msmctl.backends.target import Faults, TargetEmulator
        from msmctl.build import emulator_plant
        from msmctl.resources import resolve_spec_path

        path = Path(key_file) if key_file else proto.default_key_file()
        try:
            key, created = proto.load_or_create_key(path)
        except OSError as exc:  # the machine's, not the user's input: exit 1
            fail(f"--key-file {path}: cannot create the key file ({os_error_line(exc)})", 1)
        if plant is not None and plant.endswith((".yaml", ".yml")):
            plant = str(resolve_spec_path(plant))
        built = emulator_plant(plant)
        fs = getattr(built, "fs", None) or 2000.0
        emu = TargetEmulator((host, port), plant=built, faults=Faults.parse(fault), key=key,
                             max_samples=max(1, round(max_duration * fs)),
                             log=lambda line: typer.echo(f"msmctl target: {line}", err=True))
    except (ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"msmctl target: {'created' if created else 'using'} key file {path} "
               "(copy it to the host, owner-only)", err=True)
    typer.echo(f"msmctl target: listening on {host}:{emu.port}", err=True)
    try:
        emu.serve(max_runs=runs)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    typer.echo(f"msmctl target: served {len(emu.runs)} runs", err=True)
