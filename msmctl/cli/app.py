"""The typer app, a leaf: it imports every command module and registers its functions;
nothing in msmctl imports it but the console-script entry point.

Command modules import heavy modules inside their functions, so ``msmctl --help`` starts
instantly. Every error a user can cause (:class:`ValueError`, including
:class:`msmctl.errors.SpecError`) becomes one line on stderr and exit status 2; a traceback
means a bug in msmctl.
"""

from __future__ import annotations

import sys

import typer

from msmctl.cli import design_pi, report, reproduce, run, sweep, target, validate
from msmctl.cli._common import guard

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


def version() -> None:
    """Print the msmctl version."""
    from msmctl._version import __version__

    typer.echo(__version__)


app.command("version")(guard(version))
app.command("run")(guard(run.run))
app.command("validate")(guard(validate.validate))
app.command("target")(guard(target.target))
app.command("design-pi")(guard(design_pi.design_pi_command))
app.command("sweep")(guard(sweep.sweep))
app.command("sweep-k")(guard(sweep.sweep_k))
app.command("report")(guard(report.report))
app.command("reproduce")(guard(reproduce.reproduce))


def main() -> None:
    """Console-script entry point: switch numba's on-disk cache on, then run the app."""
    from msmctl._numba import enable_cache

    enable_cache()
    try:
        app()
    except ValueError as exc:  # user errors that escaped a command
        typer.echo(f"msmctl: error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
