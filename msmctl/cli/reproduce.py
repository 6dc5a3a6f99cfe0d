"""``msmctl reproduce``: every thesis spec shipped with msmctl, then the report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def reproduce(
    out: Annotated[
        Path,
        typer.Option(
            help="Output directory (one folder per spec, then the report).", metavar="DIR"
        ),
    ] = Path("results"),
    workers: Annotated[
        int | None, typer.Option(min=1, help="Local worker processes (default: one per core).")
    ] = None,
    backend: Annotated[
        str,
        typer.Option(
            "--backend",
            help="sim: the thesis's simulations; udp: its section-5.4 hardware "
            "experiments, on --target or on a local emulator started here.",
        ),
    ] = "sim",
    target: Annotated[
        str | None,
        typer.Option(
            "--target", help="udp: HOST:PORT of a real target (default: a local emulator per spec)."
        ),
    ] = None,
    key_file: Annotated[
        Path | None, typer.Option("--key-file", help="udp with --target: the key shared with it.")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="Override for every spec: key.path=value (e.g. sim.duration=5)."
        ),
    ] = None,
    only: Annotated[
        str | None,
        typer.Option(
            "--only", help="Only the specs whose name matches this glob, e.g. 'table5_4*'."
        ),
    ] = None,
) -> None:
    """Run the thesis's experiments (simulation, or hardware with --backend udp) and write
    the report."""
    from msmctl.runner.reproduce import main

    code = main(
        results=out,
        workers=workers,
        backend=backend,
        target=target,
        key_file=key_file,
        sets=set_ or [],
        only=only,
    )
    raise typer.Exit(code)
