"""The report's table of the adaptive actuator spec: tracking RMSE per reference and per
model, and adaptive - online in m and in % (issue 14)."""

from __future__ import annotations

from pathlib import Path

import pytest

from msmctl.report.runs import Run
from msmctl.report.tables import adaptive_tables


def _run(name, method, adaptive, ref, rmse, backend="sim", **metrics):
    config = {
        "identifier": {"method": method, "adaptive": adaptive},
        "control": {"reference": {"label": ref}},
    }
    return Run(
        path=Path(f"{method}_{adaptive}_{ref}_{backend}.h5"),
        name=name,
        kind="identification",
        status="completed",
        params={},
        metrics={"rmse_m": rmse, **metrics},
        config=config,
        signals={},
        model_class=None,
        model_arrays=None,
        backend=backend,
    )


def test_one_row_per_reference_with_the_difference_adaptive_minus_online():
    runs = [
        _run("adaptive_actuator", "nnls", False, "sine0.22mm", 30e-6),
        _run("adaptive_actuator", "rls", False, "sine0.22mm", 28e-6),
        _run(
            "adaptive_actuator", "rls", True, "sine0.22mm", 27e-6, adapt_offers=19, adapt_accepted=4
        ),
        _run("adaptive_actuator", "rls", False, "step0.2mm", 2e-6),
        _run("adaptive_actuator", "rls", True, "step0.2mm", 2.5e-6),
        _run("table5_1_adaptive", "recursive", True, "sine0.22mm", 1.0),  # not this
        _run("adaptive_actuator", "rls", True, "sine0.22mm", 40e-6, backend="udp"),
    ]
    tables = adaptive_tables(runs)
    assert [t.name for t in tables] == [
        "adaptive_adaptive_actuator_sim",
        "adaptive_adaptive_actuator_udp",
    ]
    sim = tables[0]
    assert sim.header[:4] == [
        "reference",
        "offline rmse [m]",
        "online rmse [m]",
        "adaptive rmse [m]",
    ]
    sine, step = sim.rows
    assert sine[:4] == ["sine0.22mm", 30e-6, 28e-6, 27e-6]
    assert sine[4] == pytest.approx(-1e-6) and sine[5] == pytest.approx(-100 / 28)
    assert sine[6] == "no worse" and sine[7] == "4/19"
    assert step[1] is None and step[4] == pytest.approx(0.5e-6) and step[6] == "worse"
    # hardware: no fixed runs to compare with
    (udp,) = tables[1].rows
    assert udp[3] == 40e-6 and udp[4] is None
    assert "| sine0.22mm |" in sim.to_md()
