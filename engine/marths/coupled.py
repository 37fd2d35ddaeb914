"""The coupled EADC: the paper's EKF and eq. (19) compensator extended to two
actuators whose commands both move both strokes (issue 21, item 3).

The model.  The paper's plant, eq. (1), is G_yr = k / (tau s + 1) for one
actuator.  In the maRTHS plant the two entries of a column share their
dynamics (H11 and H21 have the same zeros and poles; H12 and H22 the same
poles), so a command's dynamics belong to the command and the coupling is a
gain: with two commands r = (r1, r2),

    y = K z,   tau_j z_j' + z_j = r_j        (eq. 1 -> Y = K diag(1 / (tau_j s + 1)) R)

z_j is command j lagged by its actuator's tau_j (eq. 2 for each j), and K
the 2 x 2 DC gain matrix (K_ij: stroke i per unit of command j; eq. (1)'s
k is the 1 x 1 case).  Discretised as eq. (3) (``forward``) or with a
zero-order hold (``exact``, a = exp(-dt/tau), as ``engine.estimator``):

    z_j,k = a_j z_j,k-1 + b_j r_j,k-1,   forward a = 1 - dt/tau_j, b = dt/tau_j;
                                          exact   a = exp(-dt/tau_j), b = 1 - a.

The state, eq. (4) extended:  x = [z1, z2, tau1, tau2, K11, K12, K21, K22]
(``N_STATE`` = 8), with eq. (5)'s random walk for the six parameters.  The
measurement, eq. (6) extended, is both strokes:

    z_k = h(x_k) + v_k,   h(x) = K z = [K11 z1 + K12 z2, K21 z1 + K22 z2]

which is no longer linear in the state, so H of eq. (17) is a Jacobian:

    H = [[K11, K12, 0, 0, z1, z2, 0, 0],
         [K21, K22, 0, 0, 0, 0, z1, z2]]

and M of eq. (18) is I (2 x 2).  A of eq. (12) is the identity but for

    d z_j+ / d z_j = a_j,   d z_j+ / d tau_j = forward: dt (z_j - r_j) / tau_j^2,
                                                exact:   a_j dt (z_j - r_j) / tau_j^2,

and L of eq. (13) is I.  Eqs. (10), (11), (14)-(16) are then the paper's,
with S = H P- H^T + R I a 2 x 2 matrix.  The guards are the engine's
(``engine.estimator``): tau_j kept above ``tau_floor``, the diagonal of K
above ``k_floor``, a non-finite update leaves x and P as they were, and
while every |r| and |y| is below ``min_excitation`` times the sensors'
noise (the square root of their R, not the model's) only z is updated
(the parameters' rows of the gain zeroed, eq. (16) in Joseph form).

R is the sensors' noise variance times ``MODEL_ERROR`` (10): the model
(first-order lags, a constant K) is further from the plant than its
sensors' noise, and an EKF told only that noise grows sure of a wrong K.
With R the noise alone, two draws of the benchmark's ten on El Centro (7
and 10) lost K at 1.3-1.8 s, while the record was still weak and both
strokes moved nearly alike (so K11 and K12 cannot be told apart): on draw
10 P's K block fell from 1e-2 to 1e-7 in 60 ms on K11 = 0.01, and the
inverse then asked 113 V (draw 7) and 17 V (draw 10) of the actuators.

The compensator, eq. (19) extended.  To make y = d the lagged commands must
be w = K^-1 d; each is then led by its actuator's eq. (19) with k = 1:

    r_j = Gc_j w_j,   Gc_j = (tau_j s + 1) / (tau_j s / alpha + 1)

(``engine.compensator.compensate`` with tau_hat = tau_j, k_hat = 1).  The
inverse is guarded: when K_hat's 2-norm condition number passes
``COND_MAX`` (10; the benchmark's nominal K has 1.4) or a diagonal entry
is not above ``k_floor``, K_hat^-1 would turn estimation error into large
commands, so the compensator falls back to the decentralised command,
w_j = d_j / K_jj (each actuator's own gain, the coupling ignored).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

from ..compensator import compensate
from ..compensator import make as make_compensator
from ..config import EadcCompensator, EstimatorConfig

N_STATE = 8
Z, TAU, K = slice(0, 2), slice(2, 4), slice(4, 8)
"""Where the lagged commands, the lags and K (row-major) sit in the state."""
COND_MAX = 10.0
"""K_hat's largest condition number the compensator inverts (module docstring)."""
MODEL_ERROR = 10.0
"""The EKF's R over the sensors' noise variance (module docstring)."""
FORWARD, EXACT = "forward", "exact"
# guard flags (as engine.estimator's)
TAU_FLOOR, K_FLOOR, FROZEN, NO_EXCITATION = 1, 2, 4, 8


@dataclass(frozen=True)
class Settings:
    """The coupled EKF's settings: dt (s), discretisation, Q (z, tau, K), R
    (m^2, each stroke's sensor noise), the model's error (R's factor in the
    EKF), floors and the excitation gate (as EstimatorConfig)."""

    dt: float
    discretisation: str = FORWARD
    Q: tuple[float, float, float] = (1e-12, 1e-12, 1e-10)
    R: float = 1e-10
    model_error: float = MODEL_ERROR
    tau_floor: float = 1e-3
    k_floor: float = 0.01
    min_excitation: float = 10.0

    @classmethod
    def from_config(cls, cfg: EstimatorConfig, dt: float) -> Settings:
        """The same numbers as a decentralised EKF's config (Q and R per actuator)."""
        return cls(dt=dt, discretisation=cfg.discretisation, Q=tuple(cfg.Q), R=cfg.R,
                   tau_floor=cfg.tau_floor, k_floor=cfg.k_floor, min_excitation=cfg.min_excitation)

    @cached_property
    def Q_diagonal(self) -> np.ndarray:
        """The diagonal of eq. (11)'s Q: (z, z, tau, tau, K x 4)."""
        qz, qtau, qk = self.Q
        return np.array([qz, qz, qtau, qtau, qk, qk, qk, qk])

    @cached_property
    def gate(self) -> float:
        """The excitation gate, m: ``min_excitation`` times the sensors' noise."""
        return self.min_excitation * float(np.sqrt(self.R))


def initial_state(tau0: float = 0.01, K0=None, P0=(1e-6, 1e-4, 1e-2)) -> tuple[np.ndarray, np.ndarray]:
    """x0 and P0 of eqs. (8)-(9): z at rest, tau_j = tau0, K = K0 (None: I);
    P0 diagonal (z, tau, K)."""
    K0 = np.eye(2) if K0 is None else K0
    x = np.zeros(N_STATE)
    x[TAU] = tau0
    x[K] = np.asarray(K0, dtype=float).ravel()
    pz, ptau, pk = P0
    return x, np.diag([pz, pz, ptau, ptau, pk, pk, pk, pk])


@njit(cache=True)
def model(x, r, dt, exact):
    """f of eq. (5) extended (the a priori state, eq. 10) and A of eq. (12);
    ``exact``: the zero-order hold, else eq. (3)'s forward difference."""
    x_next = x.copy()
    A = np.eye(N_STATE)
    for j in range(2):
        z, tau = x[j], x[2 + j]
        if exact:
            a = np.exp(-dt / tau)
            b = 1.0 - a
            da_dtau = a * dt * (z - r[j]) / (tau * tau)
        else:
            a = 1.0 - dt / tau
            b = dt / tau
            da_dtau = dt * (z - r[j]) / (tau * tau)
        x_next[j] = a * z + b * r[j]
        A[j, j] = a
        A[j, 2 + j] = da_dtau
    return x_next, A


@njit(cache=True)
def measurement(x):
    """h(x) = K z (eq. 6 extended) and its Jacobian H (eq. 17)."""
    z0, z1 = x[0], x[1]
    h = np.array([x[4] * z0 + x[5] * z1, x[6] * z0 + x[7] * z1])
    H = np.zeros((2, N_STATE))
    H[0, 0], H[0, 1], H[1, 0], H[1, 1] = x[4], x[5], x[6], x[7]
    H[0, 4], H[0, 5] = z0, z1
    H[1, 6], H[1, 7] = z0, z1
    return h, H


@njit(cache=True)
def _ekf_step(x, P, Q, R, dt, exact, gate, tau_floor, k_floor, r_prev, y):
    """``ekf_step``'s body, compiled: Q the diagonal of eq. (11)'s Q (8,), R
    the EKF's measurement variance (the model's error included)."""
    x_prior, A = model(x, r_prev, dt, exact)
    P_prior = A @ P @ A.T + np.diag(Q)                          # eq. (11), L = I
    h, H = measurement(x_prior)
    PHt = P_prior @ H.T
    S = H @ PHt + R * np.eye(2)                                 # eq. (14)'s bracket, M = I
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
    gain = PHt @ S_inv                                          # eq. (14): P- H^T S^-1
    flags = 0
    if np.all(np.abs(r_prev) < gate) and np.all(np.abs(y) < gate):
        flags = NO_EXCITATION
        gain[2:, :] = 0.0
        IKH = np.eye(N_STATE) - gain @ H
        P_post = IKH @ P_prior @ IKH.T + R * (gain @ gain.T)    # eq. (16), Joseph form for this gain
    else:
        P_post = (np.eye(N_STATE) - gain @ H) @ P_prior         # eq. (16)
    x_post = x_prior + gain @ (y - h)                           # eq. (15)
    if not (np.all(np.isfinite(x_post)) and np.all(np.isfinite(P_post))):
        return FROZEN
    for j in (2, 3):
        if x_post[j] < tau_floor:
            x_post[j] = tau_floor
            flags |= TAU_FLOOR
    for j in (4, 7):
        if x_post[j] < k_floor:
            x_post[j] = k_floor
            flags |= K_FLOOR
    x[:] = x_post
    P[:, :] = 0.5 * (P_post + P_post.T)
    return flags


def ekf_step(x: np.ndarray, P: np.ndarray, s: Settings, r_prev: np.ndarray, y: np.ndarray) -> int:
    """One EKF step, eqs. (10)-(16) extended, in place on x (8,) and P (8, 8),
    from the commands r_{k-1} (2,) held over the last dt and the measured
    strokes y_k (2,).  Returns the guard flags (module docstring)."""
    return _ekf_step(x, P, s.Q_diagonal, s.R * s.model_error, s.dt, s.discretisation == EXACT,
                     s.gate, s.tau_floor, s.k_floor,
                     # contiguous copies: a column of the trial's arrays would compile (and cache) a
                     # second signature of the kernel, and two processes saving both lose one
                     np.ascontiguousarray(r_prev, dtype=float), np.ascontiguousarray(y, dtype=float))


def lagged_targets(K_hat: np.ndarray, d: np.ndarray, k_floor: float = 0.01,
                   cond_max: float = COND_MAX) -> tuple[np.ndarray, bool]:
    """w = K_hat^-1 d, the lagged commands that give the strokes d; or, when
    K_hat is near singular (cond > cond_max) or a diagonal entry is not
    above k_floor, the decentralised w_j = d_j / K_jj.  Returns (w, coupled)."""
    diag = np.diag(K_hat)
    if np.all(diag > k_floor) and np.linalg.cond(K_hat) <= cond_max:
        return np.linalg.solve(K_hat, d), True
    return d / np.maximum(diag, k_floor), False


class CoupledEADC:
    """The coupled EADC of both actuators: one EKF (module docstring) and,
    per actuator, eq. (19)'s lead (its own ``alpha``) on the decoupled
    target K_hat^-1 d."""

    def __init__(self, est: EstimatorConfig, dt: float, stroke: float, cond_max: float = COND_MAX,
                 alpha=(10.0, 10.0)):
        self.settings = Settings.from_config(est, dt)
        self.x, self.P = initial_state(est.tau0, est.k0 * np.eye(2), est.P0)
        self.leads = [make_compensator(EadcCompensator(alpha=a), dt, stroke, est.discretisation) for a in alpha]
        self.cond_max = cond_max
        self.r_prev = np.zeros(2)
        self.coupled_steps = 0

    @property
    def tau_hat(self) -> np.ndarray:
        return self.x[TAU]

    @property
    def K_hat(self) -> np.ndarray:
        return self.x[K].reshape(2, 2)

    def command(self, d_next: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The commands r_k (2,) for the targets d_{k+1} with the strokes y_k measured."""
        ekf_step(self.x, self.P, self.settings, self.r_prev, y)
        w, coupled = lagged_targets(self.K_hat, d_next, self.settings.k_floor, self.cond_max)
        self.coupled_steps += coupled
        r = np.array([compensate(par, state, w[j], y[j], self.x[2 + j], 1.0, False)[0]
                      for j, (par, state) in enumerate(self.leads)])
        self.r_prev = r
        return r
