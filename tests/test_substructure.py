"""Central difference on the NS against an independent solution (scipy.signal.lsim)."""
import numpy as np
import pytest
from scipy import signal

from engine.config import SubstructureConfig
from engine.substructure import base_isolated, make, ns_step, stable_dt


@pytest.mark.parametrize("period", [1.0, 2.0])
def test_base_isolated_masses_give_the_periods(period):
    cfg = SubstructureConfig(kind="base-isolated", isolated_period=period)
    s = base_isolated(cfg)
    m_total = s.M.sum()
    assert 2 * np.pi * np.sqrt(m_total / cfg.isolator_stiffness) == pytest.approx(period)
    m_s, k_s = s.M[1, 1], s.K[1, 1]
    assert 2 * np.pi * np.sqrt(m_s / k_s) == pytest.approx(0.4)
    assert s.C[1, 1] / (2 * np.sqrt(k_s * m_s)) == pytest.approx(0.02)


def test_central_difference_matches_lsim_with_linear_isolator():
    cfg = SubstructureConfig(kind="base-isolated", isolated_period=1.0)
    s = base_isolated(cfg)
    k_iso = cfg.isolator_stiffness
    dt, n = 1e-4, 60_000
    t = np.arange(n) * dt
    xg_dd = 3.0 * np.sin(2 * np.pi * 1.3 * t) * np.exp(-0.3 * t) + 1.5 * np.sin(2 * np.pi * 3.1 * t)
    par, state = make(s, dt)
    d = np.zeros(n)
    for k in range(n):
        F = k_iso * state[2 + 0]  # the specimen as a linear spring on x_k of DOF 0
        d[k] = state[2]
        ns_step(par, state, xg_dd[k], F)
    # the same linear system, isolator spring inside K, in state space
    K = s.K + np.diag([k_iso, 0.0])
    Minv = np.linalg.inv(s.M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ s.C]])
    B = np.concatenate([np.zeros(2), -np.ones(2)])[:, None]
    C = np.array([[1.0, 0, 0, 0]])
    _, y_ref, _ = signal.lsim((A, B, C, np.zeros((1, 1))), xg_dd, t)
    err = np.max(np.abs(d - y_ref)) / np.max(np.abs(y_ref))
    assert err < 1e-3
    assert stable_dt(s) > 10 * dt
