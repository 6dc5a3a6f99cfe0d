"""User-facing errors.

Errors a user can cause are :class:`SpecError` (a subclass of ``ValueError``) carrying the
file and key path; the CLI prints them on one line and exits with status 2.
"""

from __future__ import annotations


class SpecError(ValueError):
    """A bad spec, override or argument, located by file and dotted key path."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        self.message = message
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = ": ".join(p for p in (self.file, self.key) if p)
        return f"{where}: {self.message}" if where else self.message


class EnvironmentProblem(RuntimeError):
    """The machine, not the spec: an unwritable output directory, a full disk, too little
    memory. The CLI prints it on one line and exits with status 1."""
