"""Tracking and convergence metrics on signals with known answers."""
import numpy as np
import pytest

from engine import metrics


@pytest.mark.parametrize("lag", [0.0, 0.0004, 0.0123, -0.003])
def test_delay_of_a_shifted_sine(lag):
    dt = 1e-4
    t = np.arange(60_000) * dt
    d = 0.05 * np.sin(2 * np.pi * 2 * t)
    y = 0.05 * np.sin(2 * np.pi * 2 * (t - lag))
    assert metrics.delay(d, y, dt) == pytest.approx(lag, abs=dt / 20)


def test_nrms_and_peak_of_a_lagged_sine():
    t = np.arange(100_000) * 1e-4
    w = 2 * np.pi * 2
    d = np.sin(w * t)
    y = 0.9 * np.sin(w * t - 0.1)
    expected = 100 * abs(1 - 0.9 * np.exp(-0.1j))  # rms ratio of two sines = amplitude ratio
    assert metrics.nrms_pct(d, y) == pytest.approx(expected, rel=1e-3)
    assert metrics.peak_pct(d, y) == pytest.approx(expected, rel=1e-3)


def test_settling_time_is_the_last_exit_from_the_band():
    t = np.arange(1000) * 0.01
    x = np.where(t < 3.0, 0.5, 1.0)
    x[500] = 1.05  # one excursion at t = 5 s
    assert metrics.settling_time(t, x) == pytest.approx(5.01)


def test_fft_correlation_matches_scipy():
    from scipy import signal

    rng = np.random.default_rng(5)
    for n, m in ((1000, 600), (4097, 2000), (64, 64)):
        a, v = rng.standard_normal(n), rng.standard_normal(m)
        np.testing.assert_allclose(metrics._correlate_valid(a, v), signal.correlate(a, v, mode="valid", method="direct"),
                                   rtol=1e-9, atol=1e-9 * np.sqrt(m))
