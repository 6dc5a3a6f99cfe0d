"""Benchmark scripts write their own section of ``benchmarks/RESULTS.md``.

Each section sits between two HTML comments, ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->``, with ``NAME`` the script's name (``bench_cli``). A script run with
``--write-results`` prints as usual and then replaces its section with what it printed,
headed by the date, the machine (CPU model, core count, kernel, Python, numpy and numba
versions), the load average and the command line; every other section of the file is
left as it was. A section that is not in the file yet is appended at its end.

Use it as::

    ap = argparse.ArgumentParser(...)
    add_results_option(ap)
    args = ap.parse_args()
    with recorded("bench_grid", "msmctl run's per-run overhead", args.write_results):
        main_body()
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import os
import platform
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stdout
from pathlib import Path
from typing import TextIO

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def markers(name: str) -> tuple[str, str]:
    """The begin and end comment lines of section ``name``."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise ValueError(f"section name {name!r}: letters, digits, '_', '.', '-' only")
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with section ``name``'s body replaced by ``body`` (appended if absent).

    A marker counts only on a line of its own, so prose that quotes one is left alone.

    Parameters
    ----------
    text : str
        The whole results file.
    name : str
        The section's name, as in its markers.
    body : str
        The new content between the markers (without them).

    Returns
    -------
    str
        The new file text; everything outside the section is unchanged.

    Raises
    ------
    ValueError
        If the section's markers occur more than once, or one without the other, or the
        end marker before the begin marker.
    """
    begin, end = markers(name)
    starts = [m.start() for m in re.finditer(rf"^{re.escape(begin)}[ \t]*$", text, re.M)]
    ends = [m.end() for m in re.finditer(rf"^{re.escape(end)}[ \t]*$", text, re.M)]
    block = f"{begin}\n{body.strip()}\n{end}"
    if not starts and not ends:
        return text.rstrip("\n") + "\n\n" + block + "\n"
    if len(starts) != 1 or len(ends) != 1:
        raise ValueError(
            f"section {name!r}: {len(starts)} begin and {len(ends)} end markers, expected one each"
        )
    if ends[0] < starts[0]:
        raise ValueError(f"section {name!r}: its end marker comes before its begin marker")
    return text[: starts[0]] + block + text[ends[0] :]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _version(module: str) -> str:
    try:
        return __import__(module).__version__
    except ImportError:
        return "not installed"


def machine() -> str:
    """One line naming this machine: CPU model, core count, OS, Python, numpy, numba."""
    return (
        f"{_cpu_model()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy "
        f"{_version('numpy')}, numba {_version('numba')}"
    )


def _load() -> str:
    # on a shared machine the load says how far to trust the absolute figures
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min) at the end"


def section(
    name: str,
    title: str,
    output: str,
    when: _dt.datetime | None = None,
    argv: list[str] | None = None,
) -> str:
    """The markdown of one section: heading, date and machine, command, printed table.

    Parameters
    ----------
    name : str
        The script's name (its section's name).
    title : str
        What the script measures, for the heading.
    output : str
        What the script printed.
    when : datetime, optional
        The date and time of the run (default: now, local time).
    argv : list of str, optional
        The command's arguments after the script (default: ``sys.argv[1:]``).

    Returns
    -------
    str
        The section's body, for :func:`replace_section`.
    """
    when = when or _dt.datetime.now().astimezone()
    args = " ".join(sys.argv[1:] if argv is None else argv)
    command = f".venv/bin/python benchmarks/{name}.py {args}".rstrip()
    return (
        f"## {name}.py: {title}\n\n"
        f"{when:%Y-%m-%d %H:%M %Z}, {machine()}; {_load()}. Written by the "
        f"script (`--write-results`):\n\n"
        f"```\n$ {command}\n{output.rstrip()}\n```"
    )


def write_section(name: str, body: str, path: Path = RESULTS) -> None:
    """Replace section ``name`` of the results file ``path`` with ``body``."""
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmark results\n"
    new = replace_section(text, name, body)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new, encoding="utf-8")
    tmp.replace(path)


class _Tee(io.TextIOBase):
    """Writes go to the terminal and to a buffer."""

    def __init__(self, *streams: TextIO) -> None:
        self._streams = streams

    def write(self, s: str) -> int:
        for stream in self._streams:
            stream.write(s)
        return len(s)

    def flush(self) -> None:
        for stream in self._streams:
            stream.flush()


@contextmanager
def recorded(name: str, title: str, enabled: bool, path: Path = RESULTS) -> Iterator[None]:
    """Print as usual; with ``enabled``, on success also write what was printed as
    section ``name`` of ``path`` (a run that raises writes nothing)."""
    if not enabled:
        yield
        return
    buf = io.StringIO()
    with redirect_stdout(_Tee(sys.stdout, buf)):
        yield
    write_section(name, section(name, title, buf.getvalue()), path)
    print(f"{name}: wrote its section of {path}")


def add_results_option(ap: argparse.ArgumentParser) -> None:
    """Add ``--write-results`` to a benchmark's argument parser."""
    ap.add_argument(
        "--write-results",
        action="store_true",
        help=f"also write the printed table into its section of {RESULTS.name}",
    )
