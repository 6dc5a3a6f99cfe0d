"""Imports every command module so each registers itself on the app (one line each)."""
# ruff: noqa: F401, I001 (one import line per command, in the order they were added)
from msmctl.cli import run
from msmctl.cli import validate
from msmctl.cli import target
from msmctl.cli import design_pi
from msmctl.cli import sweep
from msmctl.cli import report
