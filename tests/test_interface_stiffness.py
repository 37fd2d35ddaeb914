"""engine.stability.interface_stiffness: Z(i w) = 1 / [(K - w^2 M + i w C)^-1]_jj
through the modes for a large substructure, checked against the solve at
every frequency (the definition), and the solve kept where the modes
cannot be trusted."""
import math

import numpy as np
import pytest

from engine import stability


def _direct(M, C, K, j, w):
    A = K[None] - (w ** 2)[:, None, None] * M[None] + 1j * w[:, None, None] * C[None]
    return np.array([1.0 / np.linalg.inv(a)[j, j] for a in A])


def _chain(n, k=1e3, m=1e3):
    K = np.diag(np.full(n, 2 * k)) - np.diag(np.full(n - 1, k), 1) - np.diag(np.full(n - 1, k), -1)
    return np.diag(np.full(n, m)), K


W = np.geomspace(2 * math.pi * 0.01, math.pi / 1e-4, 400)


@pytest.mark.parametrize("n,damping,j", [(30, "rayleigh", 0), (40, "none", 7), (24, "full", 23)])
def test_the_modes_give_the_solve_s_interface_stiffness(n, damping, j):
    rng = np.random.default_rng(n)
    M, K = _chain(n)
    if damping == "full":   # a full M, K and C, none proportional to another
        a, b, c = (rng.standard_normal((n, n)) for _ in range(3))
        M, K, C = a @ a.T + n * np.eye(n), 1e4 * b @ b.T + 1e3 * np.eye(n), 0.02 * c @ c.T
    else:
        C = 0.01 * M + 0.001 * K if damping == "rayleigh" else np.zeros((n, n))
    assert n > stability.DIRECT_MAX_DOF   # the modal path is the one under test
    Z = stability.interface_stiffness(M, C, K, j, W)
    np.testing.assert_allclose(Z, _direct(M, C, K, j, W), rtol=1e-7)


def test_a_defective_system_falls_back_to_the_solve():
    # every mode critically damped: A has a double eigenvalue per mode and no
    # full set of eigenvectors, so its modes are not trusted
    n = 20
    M, K = np.eye(n), np.diag(np.linspace(1.0, 4.0, n) ** 2)
    C = 2 * np.sqrt(K)
    assert stability._modal(M, C, K, 0, W) is None
    np.testing.assert_allclose(stability.interface_stiffness(M, C, K, 0, W), _direct(M, C, K, 0, W), rtol=1e-10)
