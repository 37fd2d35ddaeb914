"""Eq. (19) discretised with Tustin, and the baselines."""
import numpy as np
import pytest
from scipy import signal

from engine.compensator import compensate, make, tustin_coefficients
from engine.config import CompensatorConfig


def test_tustin_coefficients_match_scipy_bilinear():
    tau, k, alpha, dt = 0.025, 0.97, 10.0, 1e-3
    b0, b1, a0, a1 = tustin_coefficients(tau, k, alpha, dt)
    num, den = [tau / k, 1 / k], [tau / alpha, 1.0]  # eq. (19)
    bz, az = signal.bilinear(num, den, fs=1 / dt)
    np.testing.assert_allclose(np.array([b0, b1]) / a0, bz, rtol=1e-12)
    np.testing.assert_allclose(np.array([a0, a1]) / a0, az, rtol=1e-12)


def test_eadc_inverts_the_first_order_plant_up_to_the_added_pole():
    """Gc * Gyr = 1 / (tau s / alpha + 1): at 2 Hz the cascade lags by ~tau/alpha."""
    tau, k, alpha, dt = 0.025, 0.97, 10.0, 1e-4
    cfg = CompensatorConfig(kind="eadc", alpha=alpha)
    par, state = make(cfg, dt, stroke=1.0)
    t = np.arange(int(3.0 / dt)) * dt
    d = 0.05 * np.sin(2 * np.pi * 2.0 * t)
    r = np.array([compensate(par, state, di, 0.0, tau, k)[0] for di in d])
    a = np.exp(-dt / tau)
    y = signal.lfilter([0, k * (1 - a)], [1, -a], r)  # the plant, exact ZOH, one step behind
    sel = t > 1.0
    lag = tau / alpha
    expected = 0.05 * np.sin(2 * np.pi * 2.0 * t - np.arctan(2 * np.pi * 2.0 * lag)) / np.hypot(1, 2 * np.pi * 2.0 * lag)
    assert np.max(np.abs(y[sel] - np.roll(expected, 1)[sel])) < 0.01 * 0.05


def test_model_based_uses_the_fixed_parameters():
    dt = 1e-3
    par, state = make(CompensatorConfig(kind="model-based", tau=0.03, k=0.5, alpha=20), dt, 1.0)
    par2, state2 = make(CompensatorConfig(kind="eadc", alpha=20), dt, 1.0)
    d = np.sin(np.arange(200) * 0.05) * 0.01
    r1 = [compensate(par, state, x, 0.0, 0.01, 0.9)[0] for x in d]  # estimates ignored
    r2 = [compensate(par2, state2, x, 0.0, 0.03, 0.5)[0] for x in d]
    np.testing.assert_allclose(r1, r2, rtol=1e-14)


def test_polynomial_extrapolates_a_cubic_exactly():
    dt, delay = 1e-3, 0.008
    par, state = make(CompensatorConfig(kind="polynomial", delay=delay), dt, 10.0)
    t = np.arange(80) * dt
    cubic = lambda x: 0.3 + 2 * x - 40 * x**2 + 500 * x**3
    r = np.array([compensate(par, state, cubic(ti), 0.0, 0, 1)[0] for ti in t])
    # once the history spans three delays, r is the cubic one delay ahead
    np.testing.assert_allclose(r[24:], cubic(t[24:] + delay), rtol=1e-9)
    assert r[0] == pytest.approx(cubic(0.0), rel=1e-12)  # primed: no jump at the start


def test_none_passes_d_and_saturation_limits_to_the_stroke():
    par, state = make(CompensatorConfig(kind="none"), 1e-3, stroke=0.1)
    assert compensate(par, state, 0.05, 0.0, 0.02, 1.0) == (0.05, False)
    assert compensate(par, state, 0.5, 0.0, 0.02, 1.0) == (0.1, True)
    assert compensate(par, state, -0.5, 0.0, 0.02, 1.0) == (-0.1, True)
