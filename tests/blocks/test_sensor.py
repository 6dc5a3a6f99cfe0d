"""Sensor chain: seeded noise, quantisation, filter F."""

from __future__ import annotations

import control
import numpy as np
import pytest

from msmctl.blocks.lti import sensor_filter_tf
from msmctl.blocks.sensor import LASER_REPEATABILITY_M, Sensor, sensor_step

FS = 2000.0


def test_laser_preset_noise_statistics_and_seeding():
    s = Sensor.laser(fs=FS)
    assert s.noise_std == LASER_REPEATABILITY_M == 8e-6
    n = s.noise(20000, seed=7)
    # sample std of 20000 N(0, sigma^2) draws: relative standard error ~ 1/sqrt(2n) = 0.5 %
    assert np.std(n) == pytest.approx(8e-6, rel=0.03)
    assert abs(np.mean(n)) < 5 * 8e-6 / np.sqrt(n.size)
    assert np.array_equal(n, s.noise(20000, seed=7))
    assert not np.array_equal(n, s.noise(20000, seed=8))
    assert np.array_equal(n, np.random.default_rng(7).normal(0.0, 8e-6, 20000))


def test_noiseless_sensor_draws_zeros_and_seed_is_required():
    assert np.array_equal(Sensor(fs=FS).noise(5, seed=1), np.zeros(5))
    with pytest.raises(ValueError, match="seed"):
        Sensor.laser().noise(5, seed=None)


def test_filter_equals_python_control_on_noiseless_step():
    s = Sensor(fs=FS, filter_hz=10.0)
    n = 400
    y_meas, y = s.measure(np.full(n, 1e-4), seed=0)
    assert np.array_equal(y_meas, np.full(n, 1e-4))
    _, ref = control.forced_response(sensor_filter_tf(10.0), np.arange(n) / FS, np.ones(n))
    assert np.max(np.abs(y - 1e-4 * ref)) <= 1e-15


def test_no_filter_passes_reading_through():
    s = Sensor(fs=FS, noise_std=1e-6, filter_hz=None)
    x = np.linspace(0, 2e-4, 50)
    y_meas, y = s.measure(x, seed=3)
    assert s.filter.order == 0
    assert np.array_equal(y_meas, y)
    assert np.array_equal(y_meas, x + s.noise(50, seed=3))


def test_quantisation_rounds_to_nearest_step():
    q = 1e-6
    f = Sensor(fs=FS, quantisation=q, filter_hz=None).filter
    fx = np.zeros(0)
    vals = [0.0, 0.4e-6, 0.6e-6, 2.5e-6, -0.6e-6, 3.49e-6]
    got = [sensor_step(0.0, q, f.A, f.B, f.C, f.D, fx, v)[0] for v in vals]
    assert got == pytest.approx([0.0, 0.0, 1e-6, 3e-6, -1e-6, 3e-6], abs=1e-18)
    # noise is added before quantisation
    assert sensor_step(0.3e-6, q, f.A, f.B, f.C, f.D, fx, 0.3e-6)[0] == pytest.approx(1e-6)


def test_filter_attenuates_laser_noise():
    s = Sensor.laser(fs=FS)
    y_meas, y = s.measure(np.zeros(20000), seed=11)
    # white noise through F: output variance = sigma^2 * sum(h^2); compare to the
    # impulse response energy of the discrete filter
    h = s.filter.simulate(np.r_[1.0, np.zeros(4000)])
    expected = 8e-6 * np.sqrt(np.sum(h**2))
    assert np.std(y[1000:]) == pytest.approx(expected, rel=0.15)
    assert np.std(y[1000:]) < 0.2 * np.std(y_meas)


def test_measure_state_carries_over():
    s = Sensor(fs=FS)
    x = np.full(100, 2e-4)
    full = s.measure(x, seed=0)[1]
    st = s.new_state()
    a = s.measure(x[:40], seed=0, state=st)[1]
    b = s.measure(x[40:], seed=0, state=st)[1]
    assert np.allclose(np.r_[a, b], full, rtol=0, atol=1e-18)
    # at rest at x0 the filter outputs x0
    assert s.measure(x, seed=0, state=s.new_state(2e-4))[1] == pytest.approx(x, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"fs": 0.0}, "fs"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"quantisation": float("nan")}, "quantisation"),
        ({"filter_hz": 0.0}, "filter_hz"),
        ({"filter_hz": 1500.0}, "filter_hz"),
        ({"filter_method": "foh"}, "method"),
    ],
)
def test_bad_parameters_name_the_argument(kwargs, key):
    with pytest.raises(ValueError, match=key):
        Sensor(**kwargs)
