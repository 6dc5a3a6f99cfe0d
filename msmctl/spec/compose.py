"""Composition of specs: ``include:``, ``--set`` overrides, grid expansion, run identity.

One spec file becomes a list of fully resolved :class:`RunConfig` objects in four steps:

1. **load** the YAML (:mod:`msmctl.spec.yaml`);
2. **compose**: wherever a mapping holds ``include: <file>`` (or a list of files), the
   included file's mapping is the base and the mapping's own keys override it, deeply.
   Files are looked up relative to the including file's directory, then in the shared
   ``configs/`` blocks (or ``$MSMCTL_CONFIGS``); included files may include others;
3. **override**: each ``--set key.path=value`` (value parsed as YAML) replaces one key;
4. **expand** ``grid: {dotted.key: [values, ...]}`` into the cross product of runs, each
   point validated before anything runs.

The identity of a run is :func:`config_hash`: the sha256 of the canonical JSON of its
resolved spec.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from msmctl import resources
from msmctl.errors import SpecError
from msmctl.spec.messages import _join, validate_spec
from msmctl.spec.yaml import load_yaml, parse_yaml, read_yaml

#: the most runs one spec may expand to
MAX_GRID_POINTS = 100_000


def configs_dir() -> Path:
    """The shared blocks' directory: ``$MSMCTL_CONFIGS`` or msmctl's ``configs/``."""
    env = os.environ.get("MSMCTL_CONFIGS")
    return Path(env) if env else resources.configs_dir()


def _find_include(name: Any, base_dir: Path, shown: str, key: str) -> Path:
    if not isinstance(name, str) or not name:
        raise SpecError("expected a file name (or a list of file names)", file=shown, key=key)
    for root in (base_dir, configs_dir()):
        candidate = (root / name).resolve()
        if candidate.is_file():
            return candidate
    raise SpecError(
        f"included file {name!r} not found next to the spec or in {configs_dir()}",
        file=shown,
        key=key,
    )


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stored_file(block: dict, base_dir: Path, shown: str, key: str) -> dict:
    """``{from: path}``: the path made absolute (relative to the spec's own directory) and
    the file's ``sha256`` added; a stored ``sha256`` that the file no longer has is refused."""
    name = block["from"]
    where = _join(key, "from")
    if not isinstance(name, str) or not name:
        raise SpecError("expected the path of a run file", file=shown, key=where)
    path = (base_dir / name).resolve()
    try:
        digest = file_sha256(path)
    except OSError as exc:
        raise SpecError(
            f"cannot read {path}: {exc.strerror or exc}", file=shown, key=where
        ) from None
    stored = block.get("sha256")
    if stored is not None and stored != digest:
        raise SpecError(
            f"{path} has changed since this config was stored (sha256 "
            f"{str(stored)[:12]}..., now {digest[:12]}...)",
            file=shown,
            key=_join(key, "sha256"),
        )
    return {**block, "from": str(path), "sha256": digest}


def deep_merge(base: Any, over: Any) -> Any:
    """Merge mapping ``over`` into ``base`` recursively (``over`` wins); new objects."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = deep_merge(base[k], v) if k in base else v
        return out
    return over


def compose(data: Any, base_dir: Path, shown: str, key: str = "", _stack: tuple = ()) -> Any:
    """Resolve every ``include:`` in ``data`` (see the module docstring)."""
    if isinstance(data, list):
        return [compose(v, base_dir, shown, _join(key, i), _stack) for i, v in enumerate(data)]
    if not isinstance(data, dict):
        return data
    own = {
        k: compose(v, base_dir, shown, _join(key, k), _stack)
        for k, v in data.items()
        if k != "include"
    }
    if "from" in own and "include" not in data:
        return _stored_file(own, base_dir, shown, key)
    if "include" not in data:
        return own
    names = data["include"]
    names = names if isinstance(names, list) else [names]
    merged: dict = {}
    inc_key = _join(key, "include")
    for name in names:
        path = _find_include(name, base_dir, shown, inc_key)
        if path in _stack:
            raise SpecError(f"include cycle through {path.name}", file=shown, key=inc_key)
        block = read_yaml(path, str(path))
        if not isinstance(block, dict):
            raise SpecError("expected a mapping in an included file", file=str(path))
        block = compose(block, path.parent, str(path), "", (*_stack, path))
        merged = deep_merge(merged, block)
    return deep_merge(merged, own)


def set_path(data: dict, path: str, value: Any, shown: str, origin: str) -> None:
    """Set the dotted ``path`` in ``data`` (list items by index), creating mappings on the
    way; the key's existence is checked later, by validation."""
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise SpecError(
            f"{origin}: expected a dotted key path like sim.fs", file=shown, key=path or "<empty>"
        )
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise SpecError(
                    f"{origin}: expected a list index below {len(node)}", file=shown, key=here
                )
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                if node.get(part) is None:
                    node[part] = {}
                node = node[part]
        else:
            prev = ".".join(parts[:i])
            raise SpecError(
                f"{origin}: {prev} holds {type(node).__name__}, not a mapping", file=shown, key=here
            )


def parse_override(text: str, shown: str) -> tuple[str, Any]:
    """Split ``key.path=value`` and parse the value as YAML."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SpecError(f"--set {text!r}: expected key.path=value", file=shown)
    try:
        value = load_yaml(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise SpecError(
            f"--set: cannot parse the value {raw!r} as YAML", file=shown, key=key
        ) from None
    return key, value


@dataclass
class RunConfig:
    """One fully resolved run: the validated spec (without ``grid``), its grid point and
    the ``--set`` strings that made it (provenance only: they are already applied to
    ``spec``, so they are no part of :attr:`resolved` or :attr:`config_hash`)."""

    spec: Any
    params: dict[str, Any] = field(default_factory=dict)
    label: str = "run"
    overrides: tuple[str, ...] = ()
    #: seconds its checks took (:func:`msmctl.runner.execute.check_runs`): part of the
    #: run's ``wall_s``, no part of its config
    check_s: float = field(default=0.0, compare=False, repr=False)

    @property
    def resolved(self) -> dict:
        """The resolved spec as plain JSON-compatible data (aliases, no grid)."""
        return self.spec.model_dump(mode="json", by_alias=True, exclude={"grid"})

    @property
    def config_hash(self) -> str:
        """sha256 of the canonical JSON of :attr:`resolved`."""
        return config_hash(self.resolved)

    @property
    def yaml_text(self) -> str:
        """The resolved spec as YAML (what run files store)."""
        return yaml.safe_dump(self.resolved, sort_keys=False, allow_unicode=True)


def config_hash(resolved: dict) -> str:
    """Stable hash of a resolved config: sha256 of JSON with sorted keys, no spaces."""
    text = json.dumps(
        resolved, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _label_value(value: Any) -> str:
    if isinstance(value, list):  # e.g. a list of excitation segments
        return "+".join(_label_value(v) for v in value) or "none"
    if isinstance(value, dict):
        return str(
            value.get("label")
            or value.get("type")
            or value.get("kind")
            or value.get("method")
            or "block"
        )
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def grid_label(params: dict[str, Any]) -> str:
    """Short file-name-safe label of a grid point, e.g. ``n=20_fs=2000``."""
    if not params:
        return "run"
    text = "_".join(f"{k.split('.')[-1]}={_label_value(v)}" for k, v in params.items())
    text = re.sub(r"[^A-Za-z0-9_.+=-]", "-", text)
    return text[:80]


def load_runs(path: str | os.PathLike, sets: Iterable[str] = ()) -> list[RunConfig]:
    """Load, compose, override, expand and validate a spec file into its runs.

    Parameters
    ----------
    path : path-like
        The YAML spec.
    sets : iterable of str
        ``key.path=value`` overrides (values parsed as YAML), applied before validation.

    Returns
    -------
    list of RunConfig
        One per grid point (one if the spec has no grid), all validated.

    Raises
    ------
    SpecError
        For any bad input, naming the file, the key path and what was expected.
    """
    path = Path(path)
    shown = str(path)
    data = read_yaml(path, shown)
    if data is None:
        raise SpecError("the file is empty; expected a mapping of keys", file=shown)
    if not isinstance(data, dict):
        raise SpecError(
            f"expected a mapping of keys at the top level, got {type(data).__name__}", file=shown
        )
    data = compose(data, path.resolve().parent, shown)
    return expand(data, shown, sets)


def load_runs_from_text(
    text: str, shown: str = "<config>", sets: Iterable[str] = (), base_dir: str | os.PathLike = "."
) -> list[RunConfig]:
    """Like :func:`load_runs`, for YAML text (e.g. the ``config`` stored in a run file)."""
    data = parse_yaml(text, shown)
    if not isinstance(data, dict):
        raise SpecError("expected a mapping of keys at the top level", file=shown)
    return expand(compose(data, Path(base_dir), shown), shown, sets)


def expand(data: dict, shown: str, sets: Iterable[str] = ()) -> list[RunConfig]:
    """Apply overrides, expand the grid and validate every point (see :func:`load_runs`)."""
    data = json.loads(json.dumps(data, default=str))  # a private deep copy of plain data
    sets = tuple(sets)  # read twice: applied here, recorded in every RunConfig
    origin: dict[str, str] = {}
    parsed = []
    for text in sets:
        key, value = parse_override(text, shown)
        set_path(data, key, value, shown, "--set")
        origin[key] = f"set by --set {key}"
        parsed.append((key, value))
    grid = data.pop("grid", None)
    if grid is None:
        grid = {}
    if not isinstance(grid, dict):
        raise SpecError(
            "expected a mapping of dotted keys to lists of values", file=shown, key="grid"
        )
    # a --set of a grid axis fixes that key: the axis is dropped, the set value stays
    for key in origin:
        grid.pop(key, None)
    keys = list(grid)
    for key in keys:
        if key in ("grid", "kind", "schema_version") or key.startswith("grid."):
            raise SpecError("this key cannot be a grid axis", file=shown, key=f"grid.{key}")
        values = grid[key]
        if not isinstance(values, list) or not values:
            raise SpecError("expected a non-empty list of values", file=shown, key=f"grid.{key}")
    size = math.prod(len(grid[k]) for k in keys)  # before building: 10^8 points is 10 GB
    if size > MAX_GRID_POINTS:
        raise SpecError(
            f"the grid has {size:.4g} points; expected at most {MAX_GRID_POINTS}",
            file=shown,
            key="grid",
        )
    # a --set inside a grid axis (identifier.adapt_delay under the axis identifier) is
    # set again on every point: the axis's value would replace it silently otherwise
    inside = [
        (key, value) for key, value in parsed if any(key.startswith(axis + ".") for axis in keys)
    ]
    points = list(itertools.product(*(grid[k] for k in keys))) if keys else [()]
    runs = []
    for point in points:
        params = dict(zip(keys, point, strict=True))
        item = json.loads(json.dumps(data))
        notes = dict(origin)
        for key, value in params.items():
            set_path(item, key, json.loads(json.dumps(value)), shown, f"grid key {key}")
            notes[key] = f"grid key {key}={_label_value(value)}"
        for key, value in inside:
            set_path(item, key, json.loads(json.dumps(value)), shown, "--set")
        spec = validate_spec(item, shown, origin=notes)
        runs.append(RunConfig(spec=spec, params=params, label=grid_label(params), overrides=sets))
    return runs
