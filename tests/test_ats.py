"""The adaptive time series compensator (ATS, Chae et al. 2013): the filter
against scipy, the running sums and the bounded least squares against a
direct least squares (numpy, scipy.optimize.lsq_linear) over the same
window, bounds, rate limit and threshold, and convergence in the loop on
the first-order and benchmark rigs."""
import math

import numpy as np
import pytest
from scipy import optimize, signal

from engine import ats
from engine.compensator import N_HEADER, N_PAR, coefficients, compensate, make
from engine.config import CompensatorConfig, ConfigError, RigConfig
from engine.presets import build_config
from engine.rigs import benchmark, make_rig, simulated
from engine.run import Run
from engine.telemetry import COL

DT = 1e-3


def blocks(par, state):
    """The ATS par and state blocks inside the compensator's arrays."""
    return par[N_PAR:], state[N_HEADER + 1:]


def closed_loop(cfg, d, rig_cfg, dt=DT, inspect=None):
    """Run the ATS on a simulated rig step by step: read y_k, command r_k for
    d_{k+1}, write.  ``inspect(k, par, state)`` is called after each step."""
    par, state = make(cfg, dt, stroke=1.0)
    rig = make_rig(rig_cfg, dt)
    a = np.empty((d.size - 1, 3))
    for k in range(d.size - 1):
        y, _ = rig.read()
        r, _ = compensate(par, state, d[k + 1], y, 0.0, 1.0)
        rig.write(r)
        a[k] = coefficients(par, state)
        if inspect is not None:
            inspect(k, par, state)
    return a


def noise(n, rms, seed=1, cutoff=10.0, dt=DT):
    sos = signal.butter(4, cutoff, fs=1 / dt, output="sos")
    x = signal.sosfilt(sos, np.random.default_rng(seed).standard_normal(n))
    return rms * x / np.std(x)


def sine(amplitude, frequency=2.0, duration=3.0, dt=DT):
    t = np.arange(int(round(duration / dt))) * dt
    return amplitude * np.sin(2 * np.pi * frequency * t)


def test_filter_is_scipys_sixth_order_butterworth_in_sections():
    p = ats.parameters(CompensatorConfig(kind="ats", filter_cutoff=20.0), DT)
    sos = signal.butter(6, 20.0, fs=1 / DT, output="sos")
    n = int(p[ats.N_SECTIONS])
    assert n == 3
    np.testing.assert_array_equal(p[ats.SOS:ats.SOS + 6 * n].reshape(n, 6), sos)
    x = 0.3 + np.random.default_rng(2).standard_normal(2000)
    z = np.zeros(2 * n)
    ats._prime_filter(p, z, x[0])
    ours = np.array([ats._filter(p, z, xi) for xi in x])
    reference, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-12)


def test_start_values_are_one_the_delay_and_its_half_square():
    par, state = make(CompensatorConfig(kind="ats", delay=0.03), DT, 1.0)
    assert coefficients(par, state) == (1.0, 0.03, pytest.approx(0.03 ** 2 / 2, rel=1e-15))
    eadc = make(CompensatorConfig(kind="eadc"), DT, 1.0)
    assert all(math.isnan(c) for c in coefficients(*eadc))


def test_running_sums_and_solution_agree_with_a_direct_least_squares():
    """At many steps of closed-loop runs on band-limited noise, the running
    sums equal the sums over the window's samples, and the bounded solution
    equals numpy's lstsq (optimum inside the bounds) or scipy's lsq_linear
    (optimum on some bounds, the other coefficients free) over the same
    samples, to rounding."""
    n = 12000
    d = noise(n, 0.01)
    inside = CompensatorConfig(kind="ats", window=0.5, a0_range=(0.5, 2.0), a1_range=(0.0, 0.1),
                               a2_range=(-0.01, 0.01), min_amplitude=0.0)
    # the inverse of this plant is about a0 = 1.03, a1 = 25.3 ms, a2 = -1.2e-5 s^2
    bounded = [inside.model_copy(update={"a0_range": (0.9, 1.0), "a2_range": (0.0, 0.01)}),
               inside.model_copy(update={"a1_range": (0.0, 0.02)})]
    rig = RigConfig(kind="first-order", tau=0.025, k=0.97, noise_rms=1e-5)
    checked = {"inside": 0, "bounded": 0}

    def check(k, par, state):
        if k < 600 or k % 797:
            return
        p, s = blocks(par, state)
        w = ats.window_samples(p, s)
        assert w.shape == (500, 4)
        X, u = w[:, :3], w[:, 3]
        sums = [X[:, 0] @ X[:, 0], X[:, 0] @ X[:, 1], X[:, 0] @ X[:, 2], X[:, 1] @ X[:, 1],
                X[:, 1] @ X[:, 2], X[:, 2] @ X[:, 2], X[:, 0] @ u, X[:, 1] @ u, X[:, 2] @ u, u @ u]
        np.testing.assert_allclose(s[ats.SUMS:ats.SUMS + 10], sums, rtol=1e-11)
        a0, a1, a2, ok = ats.bounded_least_squares(p, s)
        assert ok
        lo, hi = p[ats.LO:ats.LO + 3], p[ats.HI:ats.HI + 3]
        free = np.linalg.lstsq(X, u, rcond=None)[0]
        if np.all((free > lo) & (free < hi)):
            np.testing.assert_allclose([a0, a1, a2], free, rtol=1e-10)
            checked["inside"] += 1
        else:
            ref = optimize.lsq_linear(X, u, bounds=(lo, hi), tol=1e-14, lsmr_tol="auto").x
            assert np.all(np.abs([a0, a1, a2] - ref) <= 1e-10 * (hi - lo))
            on_bound = np.isclose(ref, lo, rtol=0, atol=1e-12) | np.isclose(ref, hi, rtol=0, atol=1e-12)
            assert 1 <= np.sum(on_bound) <= 2  # a face, not a corner
            checked["bounded"] += 1

    for cfg in [inside, *bounded]:
        closed_loop(cfg, d, rig, inspect=check)
    assert checked["inside"] >= 10 and checked["bounded"] >= 20, checked


def test_bounds_and_rate_limit_hold_and_updates_come_every_16_steps():
    """A plant whose inverse lies outside the ranges (k = 0.5: a0 would be 2;
    tau = 0.1 s: a1 would be 0.2 s) drives a0 and a1 to their upper bounds at
    no more than max_change of the range per update."""
    cfg = CompensatorConfig(kind="ats", max_change=0.02)
    a = closed_loop(cfg, sine(0.02, 1.0, 6.0), RigConfig(kind="first-order", tau=0.1, k=0.5))
    lo = np.array([0.9, 0.0, 0.0])
    hi = np.array([1.1, 0.060, 3.2e-3])
    assert np.all(a >= lo) and np.all(a <= hi)
    change = np.abs(np.diff(a, axis=0))
    assert np.all(change <= 0.02 * (hi - lo) * (1 + 1e-9))
    steps = np.flatnonzero(np.any(change > 0, axis=1)) + 1  # steps at which a coefficient moved
    assert steps.size > 20 and np.all(steps % 16 == 0)
    assert steps[0] >= 1000  # not before the window (1 s) is full
    assert a[-1, 0] == pytest.approx(1.1) and a[-1, 1] == pytest.approx(0.060)


def test_nothing_adapts_below_the_amplitude_threshold():
    cfg = CompensatorConfig(kind="ats", min_amplitude=2e-3)
    rig = RigConfig(kind="first-order", tau=0.025, k=0.97, noise_rms=1e-5)
    start = (1.0, 0.025, 0.025 ** 2 / 2)
    quiet = closed_loop(cfg, sine(1.5e-3, duration=4.0), rig)
    assert np.all(quiet == start)
    loud = closed_loop(cfg, sine(3e-3, duration=4.0), rig)
    assert not np.all(loud[-1] == start)


def test_a_window_without_information_keeps_the_last_coefficients():
    cfg = CompensatorConfig(kind="ats", min_amplitude=0.0)
    a = closed_loop(cfg, np.zeros(3000), RigConfig(kind="first-order"))
    assert np.all(a == (1.0, 0.025, 0.025 ** 2 / 2))


def ats_run(preset, *sets):
    run = Run(build_config(preset, sets=["compensator.kind=ats", *sets]), out_dir=None)
    rows = []
    run.subscribe(lambda block: rows.append(block.copy()))
    assert run.execute()["state"] == "completed"
    return run.metrics, np.vstack(rows)


def uncompensated(preset):
    run = Run(build_config(preset, sets=["compensator.kind=none"]), out_dir=None)
    assert run.execute()["state"] == "completed"
    return run.metrics


def test_ats_finds_the_first_order_plants_inverse_and_removes_its_lag():
    """sim3 (tau = 25 ms, k = 0.97): the inverse of the held plant is
    1/k + ((tau - dt/2)/k) s + ...; a2 would be negative and stays at 0."""
    m, rows = ats_run("sim3")
    tau, k = 0.025, 0.97
    late = rows[rows[:, COL["t"]] >= 3.0]
    assert np.median(late[:, COL["a1"]]) == pytest.approx((tau - DT / 2) / k, abs=2e-4)
    assert np.median(late[:, COL["a0"]]) == pytest.approx(1 / k, abs=0.01)
    assert np.all(late[:, COL["a2"]] < 1e-4)
    assert m["nrms_pct"] < 0.05 * uncompensated("sim3")["nrms_pct"]
    assert abs(m["delay_ms"]) < 0.5


def test_ats_finds_the_benchmark_plants_delay_and_removes_it():
    m, rows = ats_run("benchmark")
    p = make_rig(RigConfig(kind="benchmark"), DT).par[simulated.PAR_HEADER:]
    w = 2 * np.pi * 2.0
    # the inverse of the held plant at 2 Hz, a step ahead: 1 / (G e^(-j w dt/2))
    inverse = np.exp(-0.5j * w * DT) / benchmark.response(p, w)
    late = rows[rows[:, COL["t"]] >= 3.0]
    assert np.median(late[:, COL["a1"]]) == pytest.approx(inverse.imag / w, abs=3e-4)
    a0, a2 = np.median(late[:, COL["a0"]]), np.median(late[:, COL["a2"]])
    assert a0 - w ** 2 * a2 == pytest.approx(inverse.real, abs=0.01)
    assert m["nrms_pct"] < 0.05 * uncompensated("benchmark")["nrms_pct"]
    assert abs(m["delay_ms"]) < 0.5


def test_other_compensators_publish_nan_coefficients():
    run = Run(build_config("sim3", sets=["duration=0.1"]), out_dir=None)
    rows = []
    run.subscribe(lambda block: rows.append(block.copy()))
    run.execute()
    assert np.all(np.isnan(np.vstack(rows)[:, [COL["a0"], COL["a1"], COL["a2"]]]))


@pytest.mark.parametrize("sets, message", [
    (["compensator.delay=0.08"], r"compensator.delay = 0.08 s is outside compensator.a1_range"),
    (["compensator.a0_range=[1.2, 1.1]"],
     r"compensator.a0_range = \[1.2, 1.1\] must be two finite numbers -10 <= low <= high <= 10"),
    (["compensator.filter_cutoff=600"], r"compensator.filter_cutoff = 600 Hz must be below the Nyquist "
                                        r"frequency 1/\(2 dt\) = 500 Hz"),
    (["compensator.window=0.01"], r"compensator.window = 0.01 s is 10 steps .* from compensator.update_every"),
])
def test_bad_ats_settings_are_refused_with_the_key(sets, message):
    with pytest.raises(ConfigError, match=message):
        build_config("sim3", sets=["compensator.kind=ats", *sets])
