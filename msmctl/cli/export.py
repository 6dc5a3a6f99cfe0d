"""``msmctl export SPEC``: the parameter sets of a spec's runs for a target msmctl does not
drive (Simulink Real-Time, dSPACE), as ``.mat``, JSON or HDF5 (docs/export.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def export(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML).")],
    out: Annotated[Path, typer.Option("--out", help="The file to write (.mat, .json, .h5).")],
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override: key.path=value (value parsed as YAML)."),
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option(
            "--format", help="mat (MATLAB v5), json or h5 (default: from the suffix of --out)."
        ),
    ] = None,
) -> None:
    """Write every run's parameters (PI, F, K, model, limits, reference) for a target."""
    from msmctl.resources import resolve_spec_path
    from msmctl.runner.export import export_spec

    path = export_spec(resolve_spec_path(spec), set_ or [], out=out, fmt=fmt)
    typer.echo(str(path))
