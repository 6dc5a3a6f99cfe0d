"""The typer app, a leaf: it imports every command module and registers its functions;
nothing in msmctl imports it but the console-script entry point.

Command modules import heavy modules inside their functions, so ``msmctl --help`` starts
instantly. Every error a user can cause (:class:`ValueError`, including
:class:`msmctl.errors.SpecError`) becomes one line on stderr and exit status 2; a traceback
means a bug in msmctl.
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

from msmctl.cli import design_pi, export, report, reproduce, run, sweep, target, validate
from msmctl.cli._common import guard

# typer vendors click; its exception classes are reached through the ones it exports
_UsageError = typer.BadParameter.__mro__[1]
_ClickException = typer.BadParameter.__mro__[2]


class _OneLineErrors(TyperGroup):
    """The app's click group: a usage error (unknown option, bad option value, missing
    argument) is one line on stderr and exit status 2, like every other user mistake,
    not click's framed usage block."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except _UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "msmctl"
            message = " ".join(exc.format_message().split())
            if message:  # no_args_is_help: the help was the answer
                typer.echo(f"msmctl: error: {where}: {message}", err=True)
            rv = exc.exit_code
        except _ClickException as exc:
            typer.echo(f"msmctl: error: {' '.join(exc.format_message().split())}", err=True)
            rv = exc.exit_code
        except typer.Abort:
            typer.echo("msmctl: interrupted", err=True)
            rv = 130
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=_OneLineErrors,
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
app.command("export")(guard(export.export))


def main() -> None:
    """Console-script entry point: switch numba's on-disk cache on, then run the app."""
    import os
    import tempfile

    from msmctl._numba import enable_cache, writable_dir

    enable_cache()
    # matplotlib writes a font cache under ~/.config: without a writable home it would
    # warn on every run; give it a private temporary directory instead
    mpl = os.path.join(os.path.expanduser("~"), ".config", "matplotlib")
    if "MPLCONFIGDIR" not in os.environ and not writable_dir(mpl):
        os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="msmctl-matplotlib-")
    try:
        app()
    except ValueError as exc:  # user errors that escaped a command
        typer.echo(f"msmctl: error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
