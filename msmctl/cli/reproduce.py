"""``msmctl reproduce``: every thesis spec shipped with msmctl, then the report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def reproduce(
    out: Annotated[Path, typer.Option(help="Output directory (one folder per spec, then "
                                      "the report).", metavar="DIR")] = Path("results"),
    workers: Annotated[int | None, typer.Option(min=1, help="Local worker processes "
                                                "(default: one per core).")] = None,
) -> None:
    """Run the thesis's experiments on the simulation backend and write the report."""
    from msmctl.runner.reproduce import main

    code = main(results=out, workers=workers)
    raise typer.Exit(code)
