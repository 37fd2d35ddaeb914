"""The EKF of the paper's Sect. 2.1: on-line estimation of the first-order ETS
model k/(tau s + 1), eq. (1), with the augmented state x = [y, tau, k], eq. (4).

Two pieces, kept apart (STYLE.md):

* ``ekf_step`` -- the fast kernel the loop uses: scalar code on a 3x3
  covariance, compiled with numba, a pure function of arrays;
* ``FilterpyEKF`` -- the reference backend built on
  ``filterpy.kalman.ExtendedKalmanFilter``, which the kernel must agree with.

Discretisation of the state equation, a named method as in
``scipy.signal.cont2discrete``:

* ``forward`` (the paper's, eq. 3): y_k = (1 - dt/tau) y_{k-1} + (k dt/tau) r_{k-1}.
  Against a plant that is continuous in time it biases tau_hat by about dt/2.
* ``exact`` (zero-order hold): a = exp(-dt/tau), y_k = a y_{k-1} + k (1 - a) r_{k-1}.

References
----------
The seed paper, eqs. (3)-(18).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import EstimatorConfig

FORWARD, EXACT = 0, 1
DISCRETISATIONS = {"forward": FORWARD, "exact": EXACT}

# Guard flags returned by ekf_step (bit mask).
TAU_FLOOR, K_FLOOR, FROZEN = 1, 2, 4

# Layout of the parameter vector ``par``.
P_DT, P_QY, P_QTAU, P_QK, P_R, P_TAU_FLOOR, P_K_FLOOR, P_METHOD = range(8)


def make_par(cfg: EstimatorConfig, dt: float) -> np.ndarray:
    par = np.zeros(8)
    par[P_DT] = dt
    par[P_QY], par[P_QTAU], par[P_QK] = cfg.Q
    par[P_R] = cfg.R
    par[P_TAU_FLOOR] = cfg.tau_floor
    par[P_K_FLOOR] = cfg.k_floor
    par[P_METHOD] = DISCRETISATIONS[cfg.discretisation]
    return par


def initial_state(cfg: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """x0 and P0 of eqs. (8)-(9)."""
    return np.array([cfg.y0, cfg.tau0, cfg.k0], dtype=float), np.diag(np.asarray(cfg.P0, dtype=float))


@njit(cache=True, nogil=True)
def model(x, r, dt, method):
    """State function f of eq. (5) and its Jacobian A of eq. (12) (L = I, eq. 13).

    Returns the predicted y and the first row of A; the rows for tau and k
    are the identity (random-walk parameters)."""
    y, tau, k = x[0], x[1], x[2]
    if method == FORWARD:
        # eq. (3)
        y_next = (1.0 - dt / tau) * y + (k * dt / tau) * r
        a_y = 1.0 - dt / tau
        a_tau = dt * (y - k * r) / (tau * tau)
        a_k = dt * r / tau
    else:
        a = np.exp(-dt / tau)
        y_next = a * y + k * (1.0 - a) * r
        a_y = a
        a_tau = a * dt / (tau * tau) * (y - k * r)
        a_k = (1.0 - a) * r
    return y_next, a_y, a_tau, a_k


@njit(cache=True, nogil=True)
def ekf_step(x, P, par, r_prev, z):
    """One EKF step, eqs. (10)-(18), in place on ``x`` (3,) and ``P`` (3, 3).

    Parameters
    ----------
    x, P : a posteriori state and covariance of step k-1, overwritten with step k's
    par : see ``make_par``
    r_prev : command r_{k-1} held over the last interval, m
    z : measurement y_k, m (eq. 6, H = [1 0 0], M = 1)

    Returns
    -------
    flags : bit mask of guard actions (TAU_FLOOR, K_FLOOR, FROZEN)
    innovation : z_k - h(x_k^-), m
    """
    dt = par[P_DT]
    y_next, a_y, a_tau, a_k = model(x, r_prev, dt, int(par[P_METHOD]))
    # a priori covariance, eq. (11): P- = A P A^T + Q with A = [[a_y, a_tau, a_k], I]
    A0 = (a_y, a_tau, a_k)
    Pm = np.empty((3, 3))
    # rows 1, 2 of A are identity: (A P)[i] = P[i] for i >= 1
    AP0 = np.empty(3)
    for j in range(3):
        AP0[j] = A0[0] * P[0, j] + A0[1] * P[1, j] + A0[2] * P[2, j]
    Pm[0, 0] = AP0[0] * A0[0] + AP0[1] * A0[1] + AP0[2] * A0[2]
    for i in range(1, 3):
        v = P[i, 0] * A0[0] + P[i, 1] * A0[1] + P[i, 2] * A0[2]
        Pm[i, 0] = v
        Pm[0, i] = v
        for j in range(1, 3):
            Pm[i, j] = P[i, j]
    Pm[0, 0] += par[P_QY]
    Pm[1, 1] += par[P_QTAU]
    Pm[2, 2] += par[P_QK]
    # gain, eq. (14): S = H P- H^T + R, K = P- H^T / S
    S = Pm[0, 0] + par[P_R]
    innovation = z - y_next
    K0 = Pm[0, 0] / S
    K1 = Pm[1, 0] / S
    K2 = Pm[2, 0] / S
    # a posteriori state, eq. (15)
    y_new = y_next + K0 * innovation
    tau_new = x[1] + K1 * innovation
    k_new = x[2] + K2 * innovation
    # a posteriori covariance, eq. (16): P+ = (I - K H) P-, i.e. P+[i,j] = P-[i,j] - K_i P-[0,j]
    Kv = (K0, K1, K2)
    Pn = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Pn[i, j] = Pm[i, j] - Kv[i] * Pm[0, j]

    flags = 0
    finite = np.isfinite(y_new) and np.isfinite(tau_new) and np.isfinite(k_new) and np.isfinite(innovation)
    for i in range(3):
        for j in range(3):
            if not np.isfinite(Pn[i, j]):
                finite = False
    if not finite:
        # keep the last good estimates: x and P are left as they were
        return FROZEN, innovation
    if tau_new < par[P_TAU_FLOOR]:
        tau_new = par[P_TAU_FLOOR]
        flags |= TAU_FLOOR
    if k_new < par[P_K_FLOOR]:
        k_new = par[P_K_FLOOR]
        flags |= K_FLOOR
    x[0] = y_new
    x[1] = tau_new
    x[2] = k_new
    for i in range(3):
        for j in range(3):
            P[i, j] = Pn[i, j]
    return flags, innovation


@njit(cache=True, nogil=True)
def ekf_run(x, P, par, r, z, out):
    """Run ``ekf_step`` over whole arrays: z[k] is y_k, r[k] is r_{k-1}.
    ``out`` (n, 5) receives y_hat, tau_hat, k_hat, innovation, flags."""
    for k in range(z.shape[0]):
        flags, innovation = ekf_step(x, P, par, r[k], z[k])
        out[k, 0] = x[0]
        out[k, 1] = x[1]
        out[k, 2] = x[2]
        out[k, 3] = innovation
        out[k, 4] = flags


@dataclass
class FilterpyEKF:
    """Reference backend: the same filter on ``filterpy.kalman.ExtendedKalmanFilter``.

    filterpy's update uses the Joseph form of eq. (16); for the optimal gain it
    equals (I - K H) P- and the two agree to rounding."""

    cfg: EstimatorConfig
    dt: float

    def __post_init__(self):
        from filterpy.kalman import ExtendedKalmanFilter

        method = DISCRETISATIONS[self.cfg.discretisation]
        dt = self.dt

        class _EKF(ExtendedKalmanFilter):
            def predict_x(self, u=0):
                y_next, _, _, _ = model(self.x[:, 0], float(u), dt, method)
                self.x = np.array([[y_next], [self.x[1, 0]], [self.x[2, 0]]])

        self._ekf = _EKF(dim_x=3, dim_z=1)
        x0, P0 = initial_state(self.cfg)
        self._ekf.x = x0.reshape(3, 1)
        self._ekf.P = P0.copy()
        self._ekf.Q = np.diag(np.asarray(self.cfg.Q, dtype=float))
        self._ekf.R = np.array([[self.cfg.R]])
        self._method = method
        self._H = np.array([[1.0, 0.0, 0.0]])

    @property
    def x(self) -> np.ndarray:
        return self._ekf.x[:, 0].copy()

    def step(self, r_prev: float, z: float) -> float:
        """Eqs. (10)-(16) through filterpy; returns the innovation."""
        ekf = self._ekf
        _, a_y, a_tau, a_k = model(ekf.x[:, 0], r_prev, self.dt, self._method)
        ekf.F = np.array([[a_y, a_tau, a_k], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        ekf.predict(u=r_prev)
        ekf.update(np.array([[z]]), HJacobian=lambda _x: self._H, Hx=lambda x: x[:1])
        return float(ekf.y[0, 0])
