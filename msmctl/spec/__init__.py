"""The declarative layer: YAML specs -> validated, fully resolved run configs.

:mod:`~msmctl.spec.yaml` reads YAML, :mod:`~msmctl.spec.schema` holds the pydantic
models, :mod:`~msmctl.spec.messages` turns validation errors into one line,
:mod:`~msmctl.spec.compose` resolves ``include:``, ``--set`` and ``grid``.
"""

from msmctl.spec.compose import (
    RunConfig,
    config_hash,
    configs_dir,
    expand,
    grid_label,
    load_runs,
    load_runs_from_text,
)
from msmctl.spec.messages import validate_spec
from msmctl.spec.yaml import parse_yaml, read_yaml

__all__ = [
    "RunConfig",
    "config_hash",
    "configs_dir",
    "expand",
    "grid_label",
    "load_runs",
    "load_runs_from_text",
    "parse_yaml",
    "read_yaml",
    "validate_spec",
]
