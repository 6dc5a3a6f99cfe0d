"""Every thesis spec (shortened) gives the same config hashes and bit-identical signals as
the table taken before the package was split into layers (tests/data/thesis_digests.json;
regenerate it with ``python tests/thesis_digests.py`` only for a change that is meant to
change results, and say why in the commit)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from thesis_digests import SHORT, digests

TABLE = json.loads((Path(__file__).parent / "data" / "thesis_digests.json").read_text())


@pytest.mark.parametrize("spec", sorted(SHORT))
def test_signals_equal_the_recorded_digests(spec, tmp_path):
    assert digests(spec, tmp_path) == TABLE[spec]
