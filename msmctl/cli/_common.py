"""What every command shares: the one-line error exit."""

from __future__ import annotations

import typer


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit with ``code`` (2: bad input, 1: environment)."""
    typer.echo(f"msmctl: error: {message}", err=True)
    raise typer.Exit(code)
