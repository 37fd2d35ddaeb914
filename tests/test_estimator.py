"""The EKF kernel against filterpy and against the paper's sim1/sim2 claims."""
import numpy as np
import pytest

from engine.config import EstimatorConfig
from engine.estimator import (FROZEN, TAU_FLOOR, FilterpyEKF, ekf_run, ekf_step, initial_state,
                              make_par)
from engine.presets import build_config
from engine.signals import make_excitation


def _first_order_response(r, tau, k, dt, noise_rms, seed):
    """Exact (ZOH) response of k/(tau s + 1) to r held over each step, plus white noise."""
    a = np.exp(-dt / tau)
    y = np.zeros(len(r) + 1)
    for i, ri in enumerate(r):
        y[i + 1] = a * y[i] + k * (1 - a) * ri
    return y[1:] + noise_rms * np.random.default_rng(seed).standard_normal(len(r))


def _sim1_data(n, preset="sim1"):
    cfg = build_config(preset)
    exc = make_excitation(cfg.excitation, cfg.dt, n)
    r = exc.d[:n]
    z = _first_order_response(r, cfg.rig.tau, cfg.rig.k, cfg.dt, cfg.rig.noise_rms, 3)
    return cfg, r, z


@pytest.mark.parametrize("discretisation", ["forward", "exact"])
def test_kernel_agrees_with_filterpy_on_sim1(discretisation):
    n = 10_000
    cfg, r, z = _sim1_data(n)
    # the paper's filter: every sample updates tau and k (no excitation gate)
    est = cfg.estimator.model_copy(update={"discretisation": discretisation, "min_excitation": 0.0})
    x, P = initial_state(est)
    out = np.zeros((n, 5))
    ekf_run(x, P, make_par(est, cfg.dt), r, z, out)
    ref = FilterpyEKF(est, cfg.dt)
    ref_x = np.array([(ref.step(r[i], z[i]), ref.x)[1] for i in range(n)])
    assert out[:, 4].max() == 0, "no guard may act in this comparison"
    rel = np.abs(out[:, :3] - ref_x) / np.abs(ref_x)
    assert rel[:, 1:].max() < 1e-9  # tau_hat, k_hat
    assert np.abs(out[:, 0] - ref_x[:, 0]).max() < 1e-9 * np.abs(ref_x[:, 0]).max()


def test_kernel_step_is_eqs_10_to_16():
    """One step by hand from the paper's equations, with numpy matrices."""
    est = EstimatorConfig(tau0=0.03, k0=0.5, P0=(1e-6, 1e-4, 1e-2), Q=(1e-9, 1e-8, 1e-7), R=1e-8)
    dt, r_prev, z = 1e-3, 0.02, 0.004
    x, P = initial_state(est)
    y, tau, k = x
    f = np.array([(1 - dt / tau) * y + k * dt / tau * r_prev, tau, k])  # eq. (5), (10)
    A = np.array([[1 - dt / tau, dt * (y - k * r_prev) / tau**2, dt * r_prev / tau], [0, 1, 0], [0, 0, 1]])
    Pm = A @ P @ A.T + np.diag(est.Q)  # eq. (11)
    H = np.array([[1.0, 0, 0]])
    K = Pm @ H.T / (H @ Pm @ H.T + est.R)  # eq. (14)
    x_new = f + (K * (z - f[0])).ravel()  # eq. (15)
    P_new = (np.eye(3) - K @ H) @ Pm  # eq. (16)
    flags, innovation = ekf_step(x, P, make_par(est, dt), r_prev, z)
    assert flags == 0 and innovation == pytest.approx(z - f[0], rel=1e-14)
    np.testing.assert_allclose(x, x_new, rtol=1e-13)
    np.testing.assert_allclose(P, P_new, rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("preset", ["sim1", "sim2"])
@pytest.mark.parametrize("discretisation,tolerance", [("forward", 0.04), ("exact", 0.01)])
def test_sim_estimates_converge(preset, discretisation, tolerance):
    n = 10_000
    cfg, r, z = _sim1_data(n, preset)
    est = cfg.estimator.model_copy(update={"discretisation": discretisation})
    x, P = initial_state(est)
    out = np.zeros((n, 5))
    ekf_run(x, P, make_par(est, cfg.dt), r, z, out)
    t = np.arange(n) * cfg.dt
    for col, true in ((1, cfg.rig.tau), (2, cfg.rig.k)):
        final = out[-1, col]
        assert abs(final / true - 1) < tolerance
        outside = np.nonzero(np.abs(out[:, col] / final - 1) > 0.02)[0]
        assert len(outside) == 0 or t[outside[-1]] < 2.0


def test_forward_difference_biases_tau_by_half_a_step():
    n = 10_000
    cfg, r, z = _sim1_data(n, "sim2")
    finals = {}
    for disc in ("forward", "exact"):
        est = cfg.estimator.model_copy(update={"discretisation": disc})
        x, P = initial_state(est)
        out = np.zeros((n, 5))
        ekf_run(x, P, make_par(est, cfg.dt), r, z, out)
        finals[disc] = out[-1, 1]
    # forward: 1 - dt/tau_hat = exp(-dt/tau)  =>  tau_hat ~ tau + dt/2
    assert finals["forward"] - finals["exact"] == pytest.approx(cfg.dt / 2, rel=0.15)


def test_guards_hold_tau_floor_and_freeze_on_non_finite():
    est = EstimatorConfig(tau0=0.01, k0=1.0, tau_floor=0.005, P0=(1e-6, 1e-2, 1e-2))
    par = make_par(est, 1e-3)
    x, P = initial_state(est)
    # a measurement far ahead of the model's prediction pulls tau down hard
    flags, _ = ekf_step(x, P, par, 0.01, 1.0)
    assert flags & TAU_FLOOR and x[1] == 0.005
    good_x, good_P = x.copy(), P.copy()
    flags, _ = ekf_step(x, P, par, 0.01, float("nan"))
    assert flags == FROZEN
    np.testing.assert_array_equal(x, good_x)
    np.testing.assert_array_equal(P, good_P)
