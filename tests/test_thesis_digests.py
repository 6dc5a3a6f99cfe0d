"""Every thesis spec (shortened) gives the same config hashes and bit-identical signals as
a recorded table (tests/data/thesis_digests*.json; regenerate one with ``python
tests/thesis_digests.py`` only for a change that is meant to change results, and say why in
the commit).

Bit for bit holds on one platform, not across all: ``thesis_digests.json`` was taken on the
machines of 2026-12-12, ``thesis_digests_avx2.json`` on an AMD EPYC with AVX2 and no AVX-512
(2026-12-21, numpy 2.4.6, scipy 1.17.1, numba 0.68.1), where the same code gives other last
bits in every spec with a linear block (G or F) and the same bits in the others. On that
machine neither OpenBLAS's kernel (Haswell, Sandybridge, Nehalem), numba's target CPU
(host, generic) nor numpy's SIMD level (X86_V2, X86_V3) changes a digest, so the cause is
what the two machines do not share. A run must match one recorded table whole: a change
of results matches neither."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from thesis_digests import SHORT, digests

TABLES = {
    p.name: json.loads(p.read_text())
    for p in sorted((Path(__file__).parent / "data").glob("thesis_digests*.json"))
}


def test_every_table_records_every_spec_with_the_same_config_hashes():
    assert SLOW_SPECS <= set(SHORT)
    # the platforms may differ in signal bits only, never in what was run
    assert sorted(TABLES["thesis_digests.json"]) == sorted(SHORT)
    for name, table in TABLES.items():
        assert set(table) <= set(SHORT), name  # --add extends the first table only
        for spec, runs in table.items():
            first = TABLES["thesis_digests.json"][spec]
            assert {h: r["label"] for h, r in runs.items()} == {
                h: r["label"] for h, r in first.items()
            }, (name, spec)


#: the specs whose shortened runs are the long ones (``make test`` runs them, ``make
#: test-fast`` leaves them out)
SLOW_SPECS = {
    "fig3_10_inversion.yaml",
    "fig4_2_identification.yaml",
    "fig4_8_actuator.yaml",
    "fig5_4_adaptive_pi.yaml",
    "fig5_8_slope.yaml",
    "table5_1_adaptive.yaml",
    "table5_2_tuning.yaml",
    "table5_3_tracking.yaml",
    "table5_4_energy.yaml",
}


@pytest.mark.parametrize(
    "spec",
    [pytest.param(s, marks=pytest.mark.slow) if s in SLOW_SPECS else s for s in sorted(SHORT)],
)
def test_signals_equal_the_recorded_digests(spec, tmp_path):
    got = digests(spec, tmp_path)
    assert got in [t[spec] for t in TABLES.values() if spec in t], (
        f"{spec}: matches none of {sorted(TABLES)}"
    )
