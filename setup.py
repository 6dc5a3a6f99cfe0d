"""Build hook: the wheel carries the shipped YAML and msmtarget's C sources inside the
package.

``configs/`` and ``experiments/`` stay at the top of the repository (specs include
``plant/thesis_actuator.yaml`` and so on from there). :mod:`msmctl.resources` reads
``msmctl/_data/<folder>`` when it exists, else the checkout's folder; so a wheel copies both
folders to ``msmctl/_data/`` and an editable install copies nothing. Everything else about
the package is in ``pyproject.toml``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
#: the top-level folders a wheel carries, and which of their files
SHIPPED = {"configs": ("*.yaml", "README.md"), "experiments": ("*.yaml", "README.md"),
           "target": ("*.c", "*.h", "Makefile")}  # msmtarget's sources: built on first use


class BuildPyWithData(build_py):
    """``build_py`` that also copies the shipped YAML into ``msmctl/_data/``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the checkout's folders
        target = Path(self.build_lib) / "msmctl" / "_data"
        shutil.rmtree(target, ignore_errors=True)  # no stale files from an earlier build
        for folder, patterns in SHIPPED.items():
            source = HERE / folder
            if not source.is_dir():
                raise SystemExit(f"setup.py: {source} is missing; it must ship in the wheel")
            for pattern in patterns:
                for path in sorted(source.rglob(pattern)):
                    dest = target / folder / path.relative_to(source)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(path, dest)


setup(cmdclass={"build_py": BuildPyWithData})
