"""The host's adaptive loop (Table 5.1 on hardware) is the simulation kernel's, sample for
sample: the recursive identifier stepped on the host from the plant's readings, its
weights and offset handed to the feedforward at once, gives the same currents as
``run_closed_loop(identifier=...)``."""

from __future__ import annotations

import copy

import numpy as np

from msmctl.backends.target import LoopPlant
from msmctl.build import build_model, hysteresis_only_plant
from msmctl.kinds import identification as ident
from msmctl.spec import load_runs

SPEC = "experiments/thesis/table5_1_adaptive.yaml"
SETS = ["sim.duration=3", "identifier.duration=2", "control.window=[2.5,3]",
        "validation.duration=1", "identifier.adaptive=true",
        "control.controller.feedforward.K=9.09e6"]


def test_the_host_side_adaptive_loop_reproduces_the_kernel_bit_for_bit():
    (run,) = load_runs(SPEC, SETS)
    spec = run.spec
    true = build_model(spec.model, seed=spec.seed)
    u = ident.excitation_input(spec)
    est = ident._adaptive_estimator(spec, u, true.apply(u))  # ideal sensor, no dynamics
    model = est.to_model()
    kernel = ident.control_phase(spec, true, model, copy.deepcopy(est), u.size)

    on_host = copy.deepcopy(est)
    _, controller, _, r, _ = ident._control_blocks(spec, true, model, u.size)
    controller.ff.model = ident._relay_copy(model)
    host = ident.AdaptiveHost(controller, on_host)
    host.reset()
    # the target's side: the same plant behind the emulator's step semantics
    plant = LoopPlant(hysteresis_only_plant(build_model(spec.model, seed=spec.seed),
                                            spec.sim.fs))
    plant.reset(spec.sim.fs, r.size)
    sent = np.empty(r.size)
    applied = 0.0
    for k in range(r.size):
        _, y_meas = plant.step(k, applied)
        host.applied(applied)
        u_k, _ = host.step(k, r[k], y_meas)
        applied = min(max(u_k, controller.u_lo), controller.u_hi)
        sent[k] = applied
    u_kernel = kernel["signals"]["u"][0]
    assert np.ptp(u_kernel) > 1.0  # the loop did something
    np.testing.assert_array_equal(sent, u_kernel)
    np.testing.assert_array_equal(ident._ff_weights(controller), kernel["model"].weights)


def test_as_applied_currents_replace_what_was_sent_where_the_target_reports_them():
    sent = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    # tick 0 applies nothing yet; the answer to sample 1 came late (tick 2 held 1.0), the
    # watchdog set 0 A at tick 4, sample 3 was lost
    applied = np.array([0.0, 1.0, 1.0, np.nan, 0.0])
    u, differ = ident._as_applied(sent, applied)
    np.testing.assert_array_equal(u, [1.0, 1.0, 3.0, 0.0, 5.0])
    assert differ == 2
    u, differ = ident._as_applied(sent, np.zeros(0))  # no report: as sent
    np.testing.assert_array_equal(u, sent)
    assert differ == 0
