"""Signal generators against closed forms and their defining properties."""

from __future__ import annotations

import numpy as np
import pytest

from msmctl import signals as S
from msmctl.spec.schema import (
    MultiStepSpec,
    PulseTrainSpec,
    RandomSineSpec,
    SmoothedRandomSpec,
    TriangleSpec,
)

FS = 2000.0
T = S.time_vector(FS, 8000)  # 4 s


def test_time_vector_is_k_over_fs_exactly():
    t = S.time_vector(FS, 5)
    assert t.tolist() == [0.0, 1 / FS, 2 / FS, 3 / FS, 4 / FS]


def test_sine_closed_form():
    u = S.sine(T, 2.0, 3.0, offset=1.0, phase=0.5)
    np.testing.assert_allclose(u, 1.0 + 2.0 * np.sin(2 * np.pi * 3.0 * T + 0.5), rtol=0, atol=1e-12)


def test_triangle_matches_arcsin_form_and_is_in_phase_with_sine():
    u = S.triangle(T, 2.5, 0.7, offset=2.5, phase=0.3)
    ref = 2.5 + 2.5 * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * 0.7 * T + 0.3))
    np.testing.assert_allclose(u, ref, atol=1e-7)  # arcsin loses digits near the peaks
    start = S.triangle(np.array([0.0]), 2.5, 0.1, 2.5, -np.pi / 2)
    assert start[0] == pytest.approx(0.0, abs=1e-12)  # phase -pi/2 starts at the minimum


def test_increasing_sine_envelope_grows_linearly():
    u = S.increasing_sine(T, 0.0, 2.0, 1.0, offset=2.5, duration=4.0)
    # peaks of sin at t = 0.25 + k: the amplitude there is 2 * t / 4
    for k in range(4):
        i = int(round((0.25 + k) * FS))
        assert u[i] - 2.5 == pytest.approx(2.0 * T[i] / 4.0, rel=1e-9)


def test_random_sine_amplitude_per_period_mean_and_continuity():
    rng = np.random.default_rng(1)
    u = S.random_sine(T, 0.5, 2.0, 1.0, offset=2.5, rng=rng)
    for k in range(4):
        period = u[int(k * FS) : int((k + 1) * FS)] - 2.5
        amp = period.max()
        assert 0.5 <= amp <= 2.0
        assert -period.min() == pytest.approx(amp, rel=1e-6)  # one amplitude per period
    assert np.max(np.abs(np.diff(u))) < 2 * np.pi * 2.0 / FS * 1.01  # no jumps
    assert np.mean(u) == pytest.approx(2.5, abs=1e-9)  # whole periods: mean = offset
    again = S.random_sine(T, 0.5, 2.0, 1.0, 2.5, np.random.default_rng(1))
    other = S.random_sine(T, 0.5, 2.0, 1.0, 2.5, np.random.default_rng(2))
    assert np.array_equal(u, again) and not np.array_equal(u, other)


def test_product_sine_closed_form():
    u = S.product_sine(T, 2.0, [1.0, 0.1], offset=2.5)
    ref = 2.5 + 2.0 * np.sin(2 * np.pi * T) * np.sin(2 * np.pi * 0.1 * T)
    np.testing.assert_allclose(u, ref, atol=1e-12)


def test_ramp_step_and_multi_step():
    u = S.ramp(T, 1.0, 3.0, 1.0, 2.0)
    assert u[0] == 1.0 and u[-1] == 3.0
    assert u[int(1.5 * FS)] == pytest.approx(2.0, abs=1e-12)
    s = S.step(T, 4.0, time=1.0, initial=0.5)
    assert s[int(FS) - 1] == 0.5 and s[int(FS)] == 4.0
    m = S.multi_step(T, [1.0, 2.0], [2.0, 1.0], initial=0.0)
    assert m[0] == 0.0 and m[int(1.5 * FS)] == 2.0 and m[-1] == 1.0


def test_pulse_train_duty_delay_and_count():
    u = S.pulse_train(T, 5.0, period=1.0, low=0.0, duty=0.25, delay=0.5, count=2)
    assert np.all(u[: int(0.5 * FS)] == 0.0)
    on = u == 5.0
    assert on.sum() == 2 * int(0.25 * FS)  # two pulses of a quarter period each
    assert u[int(0.5 * FS)] == 5.0 and u[int(2.5 * FS)] == 0.0


def test_smoothed_random_stays_in_range_is_smooth_and_seeded():
    rng = np.random.default_rng(4)
    u = S.smoothed_random(T, 1.0, 4.0, hold=0.25, cutoff_hz=3.0, fs=FS, rng=rng)
    assert u.min() >= 1.0 and u.max() <= 4.0
    a = 1 - np.exp(-2 * np.pi * 3.0 / FS)
    assert np.max(np.abs(np.diff(u))) <= a * 3.0 + 1e-12  # a smoother cannot jump
    assert np.ptp(u) > 1.0  # and it does move
    again = S.smoothed_random(T, 1.0, 4.0, 0.25, 3.0, FS, np.random.default_rng(4))
    assert np.array_equal(u, again)


def test_generate_clips_and_uses_run_seed_streams():
    spec = RandomSineSpec(
        amplitude_min=1.0, amplitude_max=4.0, frequency=1.0, offset=2.5, clip=(0.0, 5.0)
    )
    u = S.generate(spec, FS, 8000, seed=7)
    assert u.min() >= 0.0 and u.max() <= 5.0 and u.max() == 5.0  # clipped at some peaks
    assert np.array_equal(u, S.generate(spec, FS, 8000, seed=7))
    assert not np.array_equal(u, S.generate(spec, FS, 8000, seed=8))
    assert not np.array_equal(u, S.generate(spec, FS, 8000, seed=7, stream=2))
    own = spec.model_copy(update={"seed": 11})
    assert np.array_equal(S.generate(own, FS, 100, seed=1), S.generate(own, FS, 100, seed=2))


def test_generate_every_signal_type_is_finite_and_unit_agnostic():
    specs = [
        TriangleSpec(amplitude=1e-4, frequency=1.0, offset=1e-4, units="m"),
        MultiStepSpec(times=[0.1, 0.2], levels=[1e-4, 2e-4], units="m"),
        PulseTrainSpec(high=5.0, period=0.5),
        SmoothedRandomSpec(low=0.0, high=5.0),
    ]
    for spec in specs:
        u = S.generate(spec, FS, 1000)
        assert u.shape == (1000,) and np.all(np.isfinite(u))
    assert S.generate(specs[0], FS, 1000).max() == pytest.approx(2e-4, rel=1e-6)
