"""``msmctl validate SPEC``: check a spec (every grid point) without running it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from msmctl.cli._common import fail


def validate(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML).")],
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override: key.path=value (value parsed as YAML)."),
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print the resolved runs as JSON.")] = False,
) -> None:
    """Validate a spec, its includes, overrides and grid, and build its models."""
    from msmctl.errors import SpecError
    from msmctl.resources import resolve_spec_path
    from msmctl.runner.execute import prepare

    spec = resolve_spec_path(spec)  # a shipped spec from any working directory
    try:
        runs = prepare(spec, set_ or [])
    except SpecError as exc:
        fail(exc.one_line())
    if json_:
        typer.echo(
            json.dumps(
                {
                    "runs": [
                        {
                            "label": r.label,
                            "params": r.params,
                            "config_hash": r.config_hash,
                            "config": r.resolved,
                        }
                        for r in runs
                    ]
                }
            )
        )
    else:
        typer.echo(f"{spec}: ok, {len(runs)} run{'s' if len(runs) != 1 else ''}")
