"""The typer app. Commands live one per file and import heavy modules inside themselves,
so ``msmctl --help`` starts instantly.

Every error a user can cause (:class:`ValueError`, including :class:`msmctl.errors.SpecError`)
becomes one line on stderr and exit status 2; a traceback means a bug in msmctl.
"""

from __future__ import annotations

import sys

import typer

app = typer.Typer(
    name="msmctl",
    help="Experiment runner for hysteresis modelling, identification and position control "
    "of Magnetic Shape Memory (MSM) actuators.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Experiment runner for MSM actuators: hysteresis models, identification, control."""


@app.command()
def version() -> None:
    """Print the msmctl version."""
    from msmctl import __version__

    typer.echo(__version__)


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit with ``code`` (2: bad input)."""
    typer.echo(f"msmctl: error: {message}", err=True)
    raise typer.Exit(code)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except ValueError as exc:  # user errors that escaped a command
        typer.echo(f"msmctl: error: {exc}", err=True)
        sys.exit(2)


# Each command module adds its command(s) to ``app``; their imports stay light.
from msmctl.cli import commands  # noqa: E402, F401

if __name__ == "__main__":
    main()
