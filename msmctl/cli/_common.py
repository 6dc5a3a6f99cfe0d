"""What every command shares: the one rule for errors.

A user's mistake (:class:`ValueError`, including :class:`msmctl.errors.SpecError`) is one
line on stderr and exit status 2; an environment problem (:class:`OSError`: an unwritable
or full disk, a missing directory; :class:`MemoryError`) is one line and exit status 1;
Ctrl-C is one line and 130. A traceback means a bug in msmctl.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import typer


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit with ``code`` (2: bad input, 1: environment)."""
    typer.echo(f"msmctl: error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code)


def os_error_line(exc: OSError) -> str:
    """``path: reason`` of an OS error, on one line."""
    where = exc.filename if exc.filename is not None else ""
    reason = exc.strerror or str(exc)
    return f"{where}: {reason}" if where else reason


def guard(command: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a command so that every error a user or the environment can cause ends in one
    line and the right exit status (see the module docstring)."""

    @functools.wraps(command)
    def guarded(*args: Any, **kwargs: Any) -> Any:
        from msmctl.errors import EnvironmentProblem, SpecError

        try:
            return command(*args, **kwargs)
        except (typer.Exit, typer.Abort, SystemExit):
            raise
        except SpecError as exc:
            fail(exc.one_line())
        except EnvironmentProblem as exc:
            fail(str(exc), 1)
        except ValueError as exc:
            fail(str(exc))
        except OSError as exc:
            fail(os_error_line(exc), 1)
        except MemoryError:
            fail("out of memory (lower sim.duration or the grid size)", 1)
        except RecursionError:
            fail("input nested too deeply", 2)
        except KeyboardInterrupt:
            typer.echo("msmctl: interrupted", err=True)
            raise typer.Exit(130) from None

    return guarded
