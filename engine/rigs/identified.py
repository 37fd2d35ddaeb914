"""The identified rig: a linear model of a real rig, fitted from one of its
recordings (``engine.identify``), played back as a simulated rig so that a
planned test can be rehearsed before the rig moves (``eadc rehearse``).

The model is continuous in time, so it runs at any control period dt (a
recording made at 1 ms rehearses a test at 0.1 ms)::

    y(t) = G(s) u(t),   G(s) = num(s) / den(s),   u(t) = r(t - delay)
    F(t) = k_s y(t) + c_s y'(t)                    (spring-dashpot specimen)

with r held over each step (zero-order hold).  G is realised in state space
(x' = A x + B u, y = C x) and advanced exactly: with delay = (m + f) dt
(m whole steps, 0 <= f < 1) the input over [t_k, t_k + dt) is r_{k-m-1}
for the first f dt and r_{k-m} after it, so::

    x_{k+1} = Phi x_k + Gamma_1 r_{k-m-1} + Gamma_2 r_{k-m}
    Phi     = e^(A dt)
    Gamma_2 = int_0^((1-f) dt) e^(A s) ds B
    Gamma_1 = e^(A (1-f) dt) int_0^(f dt) e^(A s) ds B

(for f = 0 this is the plain ZOH step).  y' at t_k is C A x_k + C B u(t_k^-),
the rate just before the step's new command acts.  Measurement noise and
quantisation are added in ``engine.rigs.simulated`` like for every
simulated rig.

Layout
------
state block (float64, length ``STATE_SIZE``):

=========  ===========  ==============================================
 0..3      ``X``        model state x (padded to ``MAX_ORDER``)
 4..7      ``SCRATCH``  room for the next x (the step allocates nothing)
 8         ``COUNT``    number of commands written so far
 9..       ``RING``     the last ``RING_SIZE`` commands r, m (r_j at j mod RING_SIZE)
=========  ===========  ==============================================

par block (float64, length ``PAR_SIZE``):

=====  ===================  ====================================================
 0     ``ORDER``            n, the order of den
 1     ``DELAY_STEPS``      m, whole steps of the delay
 2     ``DELAY_FRACTION``   f, the rest of the delay, in steps (0 <= f < 1)
 3     ``K_S``              specimen stiffness k_s, N/m
 4     ``C_S``              specimen damping c_s, N s/m
 5     ``DELAY``            the delay, s
 6     ``TRUTH_FREQUENCY``  frequency of the cached equivalent lag, Hz (0: none)
 7     ``TRUTH_TAU``        cached equivalent first-order tau, s
 8     ``TRUTH_K``          cached equivalent first-order k
 9     ``CB``               C B (non-zero for a first-order G only)
 10..  ``PHI``              Phi, n_max x n_max row-major, then ``GAMMA_1``,
                            ``GAMMA_2``, ``C``, ``CA`` (n_max each), then ``NUM``
                            and ``DEN`` (n_max + 1 each, highest power first,
                            padded with leading zeros)
=====  ===================  ====================================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import MAX_MODEL_ORDER, ConfigError, RigConfig
from .servo_hydraulic import first_order_equivalent

MAX_ORDER = MAX_MODEL_ORDER
RING_SIZE = 4096

# ---- state block -----------------------------------------------------------
X = 0
SCRATCH = X + MAX_ORDER
COUNT = SCRATCH + MAX_ORDER
RING = COUNT + 1
STATE_SIZE = RING + RING_SIZE

# ---- par block -------------------------------------------------------------
(ORDER, DELAY_STEPS, DELAY_FRACTION, K_S, C_S, DELAY,
 TRUTH_FREQUENCY, TRUTH_TAU, TRUTH_K, CB) = range(10)
PHI = 10
GAMMA_1 = PHI + MAX_ORDER * MAX_ORDER
GAMMA_2 = GAMMA_1 + MAX_ORDER
C = GAMMA_2 + MAX_ORDER
CA = C + MAX_ORDER
NUM = CA + MAX_ORDER
DEN = NUM + MAX_ORDER + 1
PAR_SIZE = DEN + MAX_ORDER + 1


def _zoh_integral(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^(A h), int_0^h e^(A s) ds B), from the exponential of [[A, B], [0, 0]] h."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n]


def parameters(cfg: RigConfig, dt: float) -> np.ndarray:
    """The par block of an identified rig, its model discretised exactly at ``dt``.

    Parameters
    ----------
    cfg : RigConfig
        ``kind = identified`` with ``model`` (num, den, delay, specimen).
    dt : float
        Control period, s.

    Raises
    ------
    ConfigError
        A delay longer than the command history the rig keeps at this dt.
    """
    from scipy.signal import tf2ss

    model = cfg.model
    den = np.asarray(model.den, float)
    num = np.asarray(model.num, float)
    num, den = num / den[0], den / den[0]
    n = den.size - 1
    A, B, Cm, _ = tf2ss(num, den)
    B, Cm = B[:, 0], Cm[0]
    steps = model.delay / dt
    m = int(math.floor(steps + 1e-9))
    f = max(0.0, steps - m)
    if m + 2 >= RING_SIZE:
        raise ConfigError(f"rig.model.delay = {model.delay:g} s is {m} steps at dt = {dt:g} s: "
                          f"the identified rig keeps {RING_SIZE - 2} steps of commands; "
                          f"allowed a delay below {(RING_SIZE - 2) * dt:g} s at this dt",
                          key="rig.model.delay", value=model.delay)
    phi, _ = _zoh_integral(A, B, dt)
    phi_late, gamma_late = _zoh_integral(A, B, (1.0 - f) * dt)
    _, gamma_early = _zoh_integral(A, B, f * dt)
    p = np.zeros(PAR_SIZE)
    p[ORDER], p[DELAY_STEPS], p[DELAY_FRACTION] = n, m, f
    p[K_S], p[C_S], p[DELAY] = model.specimen_stiffness, model.specimen_damping, model.delay
    p[CB] = Cm @ B
    block = np.zeros((MAX_ORDER, MAX_ORDER))
    block[:n, :n] = phi
    p[PHI:GAMMA_1] = block.ravel()
    p[GAMMA_1:GAMMA_1 + n] = phi_late @ gamma_early
    p[GAMMA_2:GAMMA_2 + n] = gamma_late
    p[C:C + n] = Cm
    p[CA:CA + n] = Cm @ A
    p[NUM + MAX_ORDER + 1 - num.size:DEN] = num
    p[DEN + MAX_ORDER + 1 - den.size:PAR_SIZE] = den
    return p


def initial_state() -> np.ndarray:
    """The state block at rest: x = 0, no command yet."""
    return np.zeros(STATE_SIZE)


def describe(cfg: RigConfig) -> str:
    """One line naming the model, for the run metadata."""
    m = cfg.model

    def poly(c):
        return "[" + ", ".join(f"{v:.6g}" for v in c) + "]"

    text = f"identified: G(s) = {poly(m.num)} / {poly(m.den)}"
    if m.delay > 0:
        text += f", delay {m.delay * 1e3:.3g} ms"
    if m.specimen_stiffness > 0 or m.specimen_damping > 0:
        text += f", specimen {m.specimen_stiffness / 1e3:.4g} kN/m + {m.specimen_damping / 1e3:.4g} kN s/m"
    if m.source:
        text += f" (from {m.source})"
    return text


# ---- compiled kernels ------------------------------------------------------

@njit(cache=True, nogil=True)
def _command(s, j):
    """r_j, m; 0 before the first command."""
    if j < 0:
        return 0.0
    return s[RING + j % RING_SIZE]


@njit(cache=True, nogil=True)
def output(s, p):
    """Model output y (m) and specimen force F = k_s y + c_s y' (N) at t_k."""
    n = int(p[ORDER])
    y = 0.0
    rate = 0.0
    for i in range(n):
        y += p[C + i] * s[X + i]
        rate += p[CA + i] * s[X + i]
    k = int(s[COUNT])
    rate += p[CB] * _command(s, k - int(p[DELAY_STEPS]) - 1)
    return y, p[K_S] * y + p[C_S] * rate


@njit(cache=True, nogil=True)
def advance(s, p, r, t, dt):
    """Hold r (m) from t to t + dt: x_{k+1} = Phi x_k + Gamma_1 r_{k-m-1} + Gamma_2 r_{k-m}."""
    n = int(p[ORDER])
    k = int(s[COUNT])
    s[RING + k % RING_SIZE] = r
    m = int(p[DELAY_STEPS])
    early = _command(s, k - m - 1)
    late = _command(s, k - m)
    for i in range(n):
        acc = p[GAMMA_1 + i] * early + p[GAMMA_2 + i] * late
        for j in range(n):
            acc += p[PHI + MAX_ORDER * i + j] * s[X + j]
        s[SCRATCH + i] = acc
    for i in range(n):
        s[X + i] = s[SCRATCH + i]
    s[COUNT] = k + 1


@njit(cache=True, nogil=True)
def frequency_response(p, omega):
    """G(j omega) e^(-j omega delay), complex (omega in rad/s)."""
    s = 1j * omega
    num = 0j
    den = 0j
    for i in range(MAX_ORDER + 1):
        num = num * s + p[NUM + i]
        den = den * s + p[DEN + i]
    return num / den * np.exp(-1j * omega * p[DELAY])


@njit(cache=True, nogil=True)
def truth(s, p, t, dt, f_ref):
    """Equivalent first-order (tau in s, k) of the model at ``f_ref`` Hz (cached)."""
    if p[TRUTH_FREQUENCY] != f_ref:
        omega = 2.0 * math.pi * f_ref
        p[TRUTH_TAU], p[TRUTH_K] = first_order_equivalent(frequency_response(p, omega), omega)
        p[TRUTH_FREQUENCY] = f_ref
    return p[TRUTH_TAU], p[TRUTH_K]
