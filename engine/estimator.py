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

Where the parameters are held (docs/adaptation.md).  The filter learns tau
and k only from samples where the rig is the linear first-order system of
eq. (1) and where the data say something about them.  On the other samples
the update of eq. (15) is restricted to y: the gain's parameter rows are
zero, K = [P-_yy / S, 0, 0], and eq. (16) becomes the Joseph form for that
gain (a Schmidt, or "consider", update), so tau and k and their covariance
keep their a priori values (the covariance still grows by Q, eq. 11):

* no excitation (``estimator.min_excitation``, flag ``NO_EXCITATION``):
  while |r_{k-1}| and |y_k| are both below ``min_excitation`` sqrt(R),
  the rig's motion is at the level of the measurement noise.  The
  Jacobian of eq. (12) is then evaluated at a y that is mostly noise, and
  a wide prior P0 turns one such sample into a jump of tau_hat to its floor
  (the start-up of a sine faded in from zero);
* held by the caller (``hold``, flag ``HELD``): the loop holds the
  parameters while the command is saturated or the rig is (``engine.loop``).

With ``min_excitation = 0`` and no hold the step is the paper's, eqs. (10)-(18).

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

# Guard flags returned by ekf_step (bit mask).  NO_EXCITATION and HELD:
# tau and k were not updated this step (module docstring).
TAU_FLOOR, K_FLOOR, FROZEN, NO_EXCITATION, HELD = 1, 2, 4, 8, 16

# Layout of the parameter vector ``par``.
P_DT, P_QY, P_QTAU, P_QK, P_R, P_TAU_FLOOR, P_K_FLOOR, P_METHOD, P_EXCITATION = range(9)
N_PAR = 9


def make_par(cfg: EstimatorConfig, dt: float) -> np.ndarray:
    """The ``par`` vector of ``ekf_step`` (layout above) for a config and dt (s)."""
    par = np.zeros(N_PAR)
    par[P_DT] = dt
    par[P_QY], par[P_QTAU], par[P_QK] = cfg.Q
    par[P_R] = cfg.R
    par[P_TAU_FLOOR] = cfg.tau_floor
    par[P_K_FLOOR] = cfg.k_floor
    par[P_METHOD] = DISCRETISATIONS[cfg.discretisation]
    # the excitation gate as an amplitude, m
    par[P_EXCITATION] = cfg.min_excitation * np.sqrt(cfg.R)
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
def ekf_step(x, P, par, r_prev, z, hold=False):
    """One EKF step, eqs. (10)-(18), in place on ``x`` (3,) and ``P`` (3, 3).

    Parameters
    ----------
    x, P : a posteriori state and covariance of step k-1, overwritten with step k's
    par : see ``make_par``
    r_prev : command r_{k-1} held over the last interval, m
    z : measurement y_k, m (eq. 6, H = [1 0 0], M = 1)
    hold : keep tau and k: update y only (module docstring)

    Returns
    -------
    flags : bit mask of guard actions (TAU_FLOOR, K_FLOOR, FROZEN, NO_EXCITATION, HELD)
    innovation : z_k - h(x_k^-), m
    """
    dt = par[P_DT]
    y_next, a, b, c = model(x, r_prev, dt, int(par[P_METHOD]))
    # P is symmetric: work on its six distinct entries, in scalars (no arrays
    # to allocate in the hot loop).
    p00, p01, p02, p11, p12, p22 = P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]
    # a priori covariance, eq. (11): P- = A P A^T + L Q L^T, A = [[a, b, c], [0, 1, 0], [0, 0, 1]], L = I
    m00 = (a * a * p00 + b * b * p11 + c * c * p22
           + 2.0 * (a * b * p01 + a * c * p02 + b * c * p12) + par[P_QY])
    m01 = a * p01 + b * p11 + c * p12
    m02 = a * p02 + b * p12 + c * p22
    m11 = p11 + par[P_QTAU]
    m12 = p12
    m22 = p22 + par[P_QK]
    # gain, eq. (14), with H = [1 0 0] (eq. 17) and M = 1 (eq. 18): S = P-[0,0] + R
    S = m00 + par[P_R]
    k0, k1, k2 = m00 / S, m01 / S, m02 / S
    flags = 0
    if hold:
        flags = HELD
    elif abs(r_prev) < par[P_EXCITATION] and abs(z) < par[P_EXCITATION]:
        flags = NO_EXCITATION
    # a posteriori state, eq. (15)
    innovation = z - y_next
    y_new = y_next + k0 * innovation
    if flags == 0:
        tau_new = x[1] + k1 * innovation
        k_new = x[2] + k2 * innovation
        # a posteriori covariance, eq. (16): P+ = (I - K H) P-, i.e. P+[i,j] = P-[i,j] - K_i P-[0,j]
        n01 = m01 - k0 * m01
        n02 = m02 - k0 * m02
        n11 = m11 - k1 * m01
        n12 = m12 - k1 * m02
        n22 = m22 - k2 * m02
    else:
        # parameters held: K = [k0, 0, 0], and eq. (16) in the Joseph form for
        # that gain, (I - K H) P- (I - K H)^T + K R K^T: the parameter block
        # keeps P-, the cross terms shrink with y's (1 - k0)
        tau_new = x[1]
        k_new = x[2]
        n01 = (1.0 - k0) * m01
        n02 = (1.0 - k0) * m02
        n11 = m11
        n12 = m12
        n22 = m22
    n00 = m00 - k0 * m00

    # one sum is finite only if every term is: a single test for all of them
    if not np.isfinite(y_new + tau_new + k_new + innovation + n00 + n01 + n02 + n11 + n12 + n22):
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
    P[0, 0] = n00
    P[0, 1] = P[1, 0] = n01
    P[0, 2] = P[2, 0] = n02
    P[1, 1] = n11
    P[1, 2] = P[2, 1] = n12
    P[2, 2] = n22
    return flags, innovation


@njit(cache=True, nogil=True)
def ekf_run(x, P, par, r, z, out):
    """Run ``ekf_step`` over whole arrays: z[k] is y_k, r[k] is r_{k-1}.
    ``out`` (n, 5) receives y_hat, tau_hat, k_hat, innovation, flags."""
    for k in range(z.shape[0]):
        flags, innovation = ekf_step(x, P, par, r[k], z[k], False)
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
