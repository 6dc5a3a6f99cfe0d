"""A griffe extension for the API reference: Sphinx roles become code spans.

msmctl's numpydoc docstrings cross-reference with Sphinx roles (``:func:`read_run```,
``:class:`~msmctl.store.RunRecord```), which Markdown would print as they stand. This
rewrites each role to a code span of its target (``~`` keeps the last name only), so the
docstrings stay as they are for every other reader.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const):`(~?)([^`]+)`")


def _span(match: re.Match[str]) -> str:
    target = match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if match.group(1) else target}`"


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring to Markdown code spans."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(_span, obj.docstring.value)
