"""``msmctl target``: run msmtarget, the C real-time target, with a simulated plant."""

from __future__ import annotations

import os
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
        "thesis",
        help="Plant the sim I/O simulates: 'thesis' (the staircase actuator, its "
        "dynamics and the 8 um laser at 2 kHz) or a tracking, hysteresis or identification "
        "spec file (its plant, bit for bit as --backend sim simulates it).",
    ),
    runs: int = typer.Option(
        None, min=1, help="Exit after this many runs (default: until Ctrl-C)."
    ),
    key_file: str = typer.Option(
        None,
        "--key-file",
        help="The key shared with the host; created (owner-only) when "
        "missing. Default: $MSMCTL_KEY_FILE or ~/.config/msmctl/target.key.",
    ),
    log_dir: str = typer.Option(
        None,
        "--log-dir",
        help="Where the target keeps run logs until the host has stored "
        "them (default: ~/.local/state/msmctl/target-logs).",
    ),
    max_duration: float = typer.Option(
        600.0,
        "--max-duration",
        min=0.001,
        max=3600.0,
        help="Longest run the simulated plant holds noise for (s).",
    ),
    realtime: bool = typer.Option(
        True,
        "--rt/--no-rt",
        help="Ask for SCHED_FIFO and mlockall for the loop thread (where permitted).",
    ),
) -> None:
    """Build msmtarget if needed and run it with the ``sim`` I/O until Ctrl-C.

    One line per event goes to stderr (HELLO with its sender, refusals with their reason,
    BUSY, the first MAC failure per sender, each run's start and end with its counters).
    A lab's rig runs msmtarget itself with ``--io comedi`` and a config file (see the docs,
    "Running msmctl on a rig").
    """
    from msmctl.backends import protocol as proto
    from msmctl.backends.msmtarget import binary
    from msmctl.build import plant_file_for_spec
    from msmctl.resources import resolve_spec_path

    try:
        parse_bind(bind)
        path = Path(key_file) if key_file else proto.default_key_file()
        try:
            _, created = proto.load_or_create_key(path)
        except OSError as exc:  # the machine's, not the user's input: exit 1
            fail(f"--key-file {path}: cannot create the key file ({os_error_line(exc)})", 1)
        spec = str(resolve_spec_path(_thesis_plant_spec() if plant == "thesis" else plant))
        n = None if plant != "thesis" else round(max_duration * 2000.0) + 1
        data = plant_file_for_spec(spec, n)
    except (ValueError, OSError) as exc:
        fail(str(exc))
    try:
        exe = binary("msmtarget")
    except (RuntimeError, OSError) as exc:  # no compiler, no headers: the machine's
        fail(str(exc), 1)
    logs = (
        Path(log_dir)
        if log_dir
        else Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
        / "msmctl"
        / "target-logs"
    )
    work = logs.parent / f"{logs.name}-sim"  # the plant and config this command wrote
    try:
        logs.mkdir(parents=True, exist_ok=True)
        work.mkdir(exist_ok=True)
        (work / "plant.bin").write_bytes(data)
        (work / "target.conf").write_text(
            f"io = sim\nbind = {bind}\nkey_file = {path}\nlog_dir = {logs}\n"
            f"plant = {work / 'plant.bin'}\n"
        )
    except OSError as exc:
        fail(f"cannot write the target's files ({os_error_line(exc)})", 1)
    typer.echo(
        f"msmctl target: {'created' if created else 'using'} key file {path} "
        "(copy it to the host, owner-only)",
        err=True,
    )
    args = [str(exe), "--config", str(work / "target.conf")]
    if runs:
        args += ["--runs", str(runs)]
    if not realtime:
        args.append("--no-rt")
    os.execv(exe, args)  # msmtarget itself takes Ctrl-C: 0 A, the log kept


def _thesis_plant_spec() -> str:
    """The spec whose plant is 'thesis': Table 5.4's on hardware (the actuator, its
    dynamics and the laser)."""
    return "experiments/thesis/hardware/table5_4_energy.yaml"
