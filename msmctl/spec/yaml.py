"""Reading YAML specs: safe, YAML 1.2 floats, bounded nesting, no recursive aliases.

Every problem becomes a one-line :class:`msmctl.errors.SpecError` naming the file and,
for syntax errors, the line and column.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from msmctl.errors import SpecError

#: deeper nesting than this is refused (Python's recursion limit is 1000; specs need ~8)
MAX_DEPTH = 100
#: more nodes than this, counted with aliases expanded, is refused ("billion laughs")
MAX_NODES = 1_000_000


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``1e6`` and ``1.0e6`` are numbers.

    YAML 1.1 (PyYAML's default) wants a sign in the exponent and reads ``1.0e6`` as a
    string, which would leave strings in grid parameters and run-file attributes.
    """


_FLOAT_12 = re.compile(
    r"""^(?:
    [-+]?(?:[0-9][0-9_]*)?\.[0-9_]*(?:[eE][-+]?[0-9]+)?
  | [-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
  | [-+]?\.(?:inf|Inf|INF)
  | \.(?:nan|NaN|NAN))$""",
    re.X,
)

_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:float"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def _refuse_duplicate_keys(node: yaml.MappingNode) -> None:
    """A key given twice in one mapping is a mistake (YAML would keep the last silently);
    merge keys (``<<``) may repeat what they merge."""
    seen: dict = {}
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = key_node.value
        if key in seen:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key {key!r} appears twice in one mapping (first at line {seen[key].line + 1})",
                mark,
            )
        seen[key] = key_node.start_mark


def _check_node(node: yaml.Node, depth: int, stack: set[int], count: list[int]) -> None:
    """Refuse a node graph that is too deep, too large once its aliases are expanded, or
    that refers to itself (before construction, which would recurse without end)."""
    count[0] += 1
    if count[0] > MAX_NODES:
        raise ValueError(f"more than {MAX_NODES} values once aliases are expanded")
    if depth > MAX_DEPTH:
        raise ValueError(f"nesting deeper than {MAX_DEPTH} levels")
    if id(node) in stack:
        raise ValueError("a YAML alias refers to the node that contains it")
    if isinstance(node, yaml.SequenceNode):
        children = node.value
    elif isinstance(node, yaml.MappingNode):
        _refuse_duplicate_keys(node)
        children = [c for pair in node.value for c in pair]
    else:
        return
    stack.add(id(node))
    for child in children:
        _check_node(child, depth + 1, stack, count)
    stack.discard(id(node))


def load_yaml(text: str) -> Any:
    """Parse YAML text with :class:`_Loader` (safe, YAML 1.2 floats, checked nesting).

    Raises
    ------
    yaml.YAMLError
        For a syntax error.
    ValueError
        For nesting beyond :data:`MAX_DEPTH` or a recursive alias.
    """
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_node(node, 0, set(), [0])
        return loader.construct_document(node)
    finally:
        loader.dispose()


def parse_yaml(text: str, shown: str) -> Any:
    """Parse YAML text; any problem becomes a :class:`SpecError` (with line and column
    for syntax errors)."""
    try:
        return load_yaml(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else None
        what = exc.problem or exc.context or "invalid YAML"
        raise SpecError(f"YAML syntax error: {what}", file=shown, key=where) from None
    except yaml.YAMLError as exc:
        raise SpecError(f"YAML error: {exc}", file=shown) from None
    except (ValueError, RecursionError) as exc:
        msg = str(exc) if isinstance(exc, ValueError) else "nesting too deep"
        raise SpecError(f"YAML structure refused: {msg}", file=shown) from None


def read_yaml(path: Path, shown: str) -> Any:
    """Read and parse a YAML file; unreadable files become a :class:`SpecError`."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SpecError(f"cannot read file: {reason}", file=shown) from None
    return parse_yaml(text, shown)
