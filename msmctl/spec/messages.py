"""Validation errors as one line: the dotted key path and what was expected."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from msmctl.errors import SpecError
from msmctl.spec.schema import SPEC_ADAPTER


def _join(key: str, part: Any) -> str:
    return f"{key}.{part}" if key else str(part)


_MESSAGES = {
    "missing": "required key is missing",
    "extra_forbidden": "unknown key",
    "finite_number": "expected a finite number",
}


def _error_path(loc: Sequence[Any], data: Any) -> str:
    """Dotted key path of a pydantic error location, without union member tags."""
    parts: list[str] = []
    node = data
    for i, item in enumerate(loc):
        more = i < len(loc) - 1
        if isinstance(node, dict):
            tags = (node.get("type"), node.get("kind"), node.get("method", "recursive"))
            if item in tags and item not in node:
                continue  # a discriminated union's tag
            if item in node and not (item == "from" and more):
                parts.append(str(item))
                node = node[item]
                continue
            if item in ("gains", "design", "from") and more:
                continue
        elif isinstance(node, list) and isinstance(item, int) and item < len(node):
            parts.append(str(item))
            node = node[item]
            continue
        elif isinstance(item, str) and i > 0 and not isinstance(node, dict | list):
            continue  # a plain union's member name after a scalar
        parts.append(str(item))
        node = None
    return ".".join(parts)


_EXPECTED = {
    "int_parsing": "expected an integer",
    "int_type": "expected an integer",
    "int_from_float": "expected an integer",
    "float_parsing": "expected a number",
    "float_type": "expected a number",
    "string_type": "expected a string",
    "bool_parsing": "expected true or false",
    "bool_type": "expected true or false",
    "list_type": "expected a list",
    "tuple_type": "expected a list",
    "dict_type": "expected a mapping",
    "model_type": "expected a mapping",
    "model_attributes_type": "expected a mapping",
}


_BOUNDS = {
    "greater_than": ("gt", ">"),
    "greater_than_equal": ("ge", ">="),
    "less_than": ("lt", "<"),
    "less_than_equal": ("le", "<="),
}


def _describe(err: dict) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    if kind == "missing" and err["loc"] and isinstance(err["loc"][-1], int):
        msg = "expected a list of two numbers [low, high]"
    elif kind in _MESSAGES:
        msg = _MESSAGES[kind]
    elif kind in _EXPECTED:
        msg = _EXPECTED[kind]
    elif kind in _BOUNDS:
        key, op = _BOUNDS[kind]
        msg = f"expected a number {op} {ctx.get(key)}"
    elif kind == "string_pattern_mismatch":
        msg = f"expected a string matching {ctx.get('pattern')}"
    elif kind == "literal_error":
        msg = f"expected {ctx.get('expected', 'one of the allowed values')}"
    elif kind in ("too_short", "too_long"):
        msg = err["msg"].replace("List should have", "expected")
        msg = msg.replace("Tuple should have", "expected").split(" after validation")[0]
    elif kind == "union_tag_not_found":
        msg = f"expected a {ctx.get('discriminator', 'type')} key"
    else:
        msg = err["msg"]
        for prefix in ("Value error, ", "Assertion failed, "):
            if msg.startswith(prefix):
                msg = msg[len(prefix) :]
        if msg.startswith("Input should be "):
            msg = "expected " + msg[len("Input should be ") :]
    if (
        kind not in ("missing", "extra_forbidden", "value_error", "union_tag_not_found")
        and "input" in err
        and not isinstance(err["input"], dict | list)
    ):
        msg += f" (got {err['input']!r})"
    return msg


def _union_first(errors: list[dict]) -> list[dict]:
    """Prefer errors that are not the noise of trying every member of a plain union."""
    return sorted(
        errors,
        key=lambda e: (
            e["type"]
            in (
                "float_type",
                "int_type",
                "none_required",
                "string_type",
                "list_type",
                "literal_error",
                "dict_type",
            ),
            len(e["loc"]),
        ),
    )


def validate_spec(data: Any, shown: str, *, origin: dict[str, str] | None = None) -> Any:
    """Validate composed spec data; the first error becomes a one-line :class:`SpecError`.

    ``origin`` maps key paths set by ``--set`` or ``grid`` to a note appended to errors
    located at or below them.
    """
    if not isinstance(data, dict):
        raise SpecError(
            f"expected a mapping of keys at the top level, got {type(data).__name__}", file=shown
        )
    try:
        return SPEC_ADAPTER.validate_python(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        err = _union_first(errors)[0]
        path = _error_path(err["loc"], data)
        msg = _describe(err)
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            ctx = err.get("ctx") or {}
            disc = str(ctx.get("discriminator", "")).strip("'")
            if disc.startswith("_model_tag"):
                disc = "type"
                if err["type"] == "union_tag_not_found":
                    msg = "expected a type key (preisach, piecewise, kp) or a from key"
            elif disc.startswith("_method_tag"):
                disc = "method"
            elif disc.startswith("_"):
                disc = ""
            if disc:
                path = _join(path, disc)
            if "expected_tags" in ctx:
                msg = f"expected one of {ctx['expected_tags']}"
                if "tag" in ctx:
                    msg += f" (got {ctx['tag']!r})"
        for key, note in (origin or {}).items():
            if path == key or path.startswith(key + "."):
                msg += f" ({note})"
                break
        if len(errors) > 1:
            msg += f" [and {len(errors) - 1} more error{'s' if len(errors) > 2 else ''}]"
        raise SpecError(msg, file=shown, key=path or None) from None
