"""The RTHS benchmark plant (Silva, Gomez, Maghareh, Dyke, Spencer 2020) as a rig.

The benchmark control problem for real-time hybrid simulation models its
actuator and specimen as linear blocks, the loop closed on the measured
displacement x (DESIGN.md, "Facts for the next capabilities")::

    servo-valve   Gs = a1b0 / (s^2 + b1 s + b2)
    chamber       Ga = 1 / (s + a3)
    specimen      Ge = 1 / (m_e s^2 + c_e s + k_e),   c_e = 2 zeta_e sqrt(k_e m_e)
    oil column    G0 = Ga Ge / (1 + a2 s Ga Ge)
    closed loop   G(s) = gain a1b0 / ((s^2 + b1 s + b2) ((s + a3)(m_e s^2 + c_e s + k_e) + a2 s) + a1b0)

As a state-space model with the states of those blocks::

    x'  = v
    v'  = (f_a - c_e v - k_e x) / m_e       piston and specimen
    f_a' = -a3 f_a + q - a2 v               chamber: actuator force, oil-column feedback
    q'' = -b1 q' - b2 q + a1b0 (gain u - x)  servo-valve, driven by the tracking error

(x in m, f_a in N, q in N/s), so x = G(s) u.  The specimen force is
F = k_e x + c_e x'.  The plant is discretised exactly for a command held
over each step (zero-order hold): ``[Ad Bd; 0 1] = expm([A B; 0 0] dt)``,
computed once in ``parameters``, so the rig is exact at any dt and a step
costs 30 multiplications.  With the nominal values the DC gain is 1.0075
and the phase delay -angle(G)/omega 25.05 ms at 0.5 Hz, 24.96 ms at 1 Hz,
24.63 ms at 2 Hz; sampled through the hold, half a step more.

``truth`` reports the first-order lag k/(tau s + 1) with the same phase and
magnitude as the continuous G at the reference frequency:
tau = tan(-angle G)/omega, k = |G| sqrt(1 + (omega tau)^2) (as the
servo-hydraulic rig does); at 2 Hz tau = 25.45 ms, k = 1.025.

Layout
------
state block (float64, length ``STATE_SIZE``):

====  ===============  ================================================
 0    ``X``            displacement x, m
 1    ``V``            velocity x', m/s
 2    ``FORCE``        actuator force f_a, N
 3    ``VALVE``        servo-valve output q, N/s
 4    ``VALVE_RATE``   its rate q', N/s^2
====  ===============  ================================================

par block (float64, length ``PAR_SIZE``):

=======  ====================  ==============================================
 0       ``GAIN``              command gain
 1       ``A1B0``              servo-valve gain, N/(m s^3)
 2       ``A2``                oil-column feedback, N/m
 3       ``A3``                chamber pole, 1/s
 4       ``B1``                servo-valve b1, 1/s
 5       ``B2``                servo-valve b2, 1/s^2
 6       ``M_E``               moving mass, kg
 7       ``K_E``               specimen stiffness, N/m
 8       ``C_E``               specimen damping, N s/m
 9       ``TRUTH_FREQUENCY``   frequency of the cached truth, Hz (0: none yet)
 10      ``TRUTH_TAU``         cached equivalent first-order tau, s
 11      ``TRUTH_K``           cached equivalent first-order k
 12-36   ``AD``                Ad, row by row (5 x 5)
 37-41   ``BD``                Bd (5)
=======  ====================  ==============================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import ConfigError, RigConfig
from .servo_hydraulic import first_order_equivalent

# ---- state block -----------------------------------------------------------
X, V, FORCE, VALVE, VALVE_RATE = range(5)
STATE_SIZE = 5

# ---- par block -------------------------------------------------------------
(GAIN, A1B0, A2, A3, B1, B2, M_E, K_E, C_E, TRUTH_FREQUENCY, TRUTH_TAU, TRUTH_K) = range(12)
AD = 12
BD = AD + STATE_SIZE * STATE_SIZE
PAR_SIZE = BD + STATE_SIZE


def continuous_model(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (5 x 5) and B (5) of the state-space model in the module docstring."""
    A = np.zeros((STATE_SIZE, STATE_SIZE))
    A[X, V] = 1.0
    A[V, X] = -p[K_E] / p[M_E]
    A[V, V] = -p[C_E] / p[M_E]
    A[V, FORCE] = 1.0 / p[M_E]
    A[FORCE, V] = -p[A2]
    A[FORCE, FORCE] = -p[A3]
    A[FORCE, VALVE] = 1.0
    A[VALVE, VALVE_RATE] = 1.0
    A[VALVE_RATE, X] = -p[A1B0]
    A[VALVE_RATE, VALVE] = -p[B2]
    A[VALVE_RATE, VALVE_RATE] = -p[B1]
    B = np.zeros(STATE_SIZE)
    B[VALVE_RATE] = p[A1B0] * p[GAIN]
    return A, B


def parameters(cfg: RigConfig, dt: float) -> np.ndarray:
    """The par block of a benchmark rig, with the exact ZOH step for dt.

    Parameters
    ----------
    cfg : RigConfig
        Uses ``cfg.benchmark`` (gain, a1b0, a2, a3, b1, b2, m_e, k_e, zeta_e).
    dt : float
        Control period, s.

    Returns
    -------
    numpy.ndarray
        float64 array laid out as in the module docstring.
    """
    from scipy.linalg import expm  # build time only: keeps scipy out of the engine's import

    b = cfg.benchmark
    p = np.zeros(PAR_SIZE)
    p[GAIN], p[A1B0], p[A2], p[A3], p[B1], p[B2] = b.gain, b.a1b0, b.a2, b.a3, b.b1, b.b2
    p[M_E], p[K_E] = b.m_e, b.k_e
    p[C_E] = 2.0 * b.zeta_e * math.sqrt(b.k_e * b.m_e)
    A, B = continuous_model(p)
    M = np.zeros((STATE_SIZE + 1, STATE_SIZE + 1))
    M[:STATE_SIZE, :STATE_SIZE] = A * dt
    M[:STATE_SIZE, STATE_SIZE] = B * dt
    E = expm(M)
    p[AD:BD] = E[:STATE_SIZE, :STATE_SIZE].ravel()
    p[BD:PAR_SIZE] = E[:STATE_SIZE, STATE_SIZE]
    return p


def initial_state() -> np.ndarray:
    """The state block at rest."""
    return np.zeros(STATE_SIZE)


def denominator(p: np.ndarray) -> np.ndarray:
    """Coefficients of G's denominator, highest power first."""
    actuator = np.polyadd(np.polymul([1.0, p[A3]], [p[M_E], p[C_E], p[K_E]]), [p[A2], 0.0])
    return np.polyadd(np.polymul([1.0, p[B1], p[B2]], actuator), [p[A1B0]])


def check_stable(p: np.ndarray) -> None:
    """Refuse a parameter set whose closed loop is unstable, naming the pole."""
    poles = np.roots(denominator(p))
    worst = poles[np.argmax(poles.real)]
    if worst.real >= 0:
        raise ConfigError(
            f"rig.benchmark: these parameters make the benchmark plant unstable (pole at "
            f"{worst.real:.3g} {'+' if worst.imag >= 0 else '-'} {abs(worst.imag):.3g}j rad/s): "
            "move them back towards the nominal values (gain 1.0261, a1b0 2.1283e13, a2 4.2297e6, a3 3.3, "
            "b1 425, b2 9.9976e4, m_e 29.13, k_e 1.19e6, zeta_e 0.0097)")


def describe(cfg: RigConfig, p: np.ndarray) -> str:
    """One line naming the plant, its DC gain and its equivalent first-order lag at 1 Hz."""
    tau, k = equivalent_at(p, 1.0)
    b = cfg.benchmark
    return (f"benchmark plant (Silva et al. 2020): gain {b.gain:g}, a1b0 {b.a1b0:g}, a2 {b.a2:g}, a3 {b.a3:g}, "
            f"b1 {b.b1:g}, b2 {b.b2:g}, m_e {b.m_e:g} kg, k_e {b.k_e:g} N/m, zeta_e {b.zeta_e:g}; "
            f"DC gain {response(p, 0.0).real:.4f}, ~ first-order at 1 Hz: tau = {tau * 1e3:.2f} ms, k = {k:.4f}")


# ---- compiled kernels ------------------------------------------------------

@njit(cache=True, nogil=True)
def response(p, omega):
    """The continuous G(j omega) (omega in rad/s), complex."""
    s = 1j * omega
    actuator = (s + p[A3]) * (p[M_E] * s * s + p[C_E] * s + p[K_E]) + p[A2] * s
    return p[GAIN] * p[A1B0] / ((s * s + p[B1] * s + p[B2]) * actuator + p[A1B0])


@njit(cache=True, nogil=True)
def equivalent_at(p, frequency):
    """(tau in s, k) of the first-order lag with G's phase and magnitude at ``frequency`` Hz."""
    omega = 2.0 * math.pi * frequency
    return first_order_equivalent(response(p, omega), omega)


@njit(cache=True, nogil=True)
def output(s, p):
    """True displacement x (m) and specimen force F = k_e x + c_e x' (N), before measurement."""
    return s[X], p[K_E] * s[X] + p[C_E] * s[V]


@njit(cache=True, nogil=True)
def _row(s, p, i, u):
    """Row i of Ad s + Bd u."""
    acc = p[BD + i] * u
    for j in range(STATE_SIZE):
        acc += p[AD + STATE_SIZE * i + j] * s[j]
    return acc


@njit(cache=True, nogil=True)
def advance(s, p, r, t, dt):
    """Advance from ``t`` to ``t + dt`` (s) holding the command ``r`` (m): s <- Ad s + Bd r."""
    x, v, f, q, qd = _row(s, p, 0, r), _row(s, p, 1, r), _row(s, p, 2, r), _row(s, p, 3, r), _row(s, p, 4, r)
    s[X], s[V], s[FORCE], s[VALVE], s[VALVE_RATE] = x, v, f, q, qd


@njit(cache=True, nogil=True)
def truth(s, p, t, dt, f_ref):
    """Equivalent first-order (tau in s, k) at ``f_ref`` Hz, cached in ``p`` per frequency."""
    if p[TRUTH_FREQUENCY] != f_ref:
        p[TRUTH_TAU], p[TRUTH_K] = equivalent_at(p, f_ref)
        p[TRUTH_FREQUENCY] = f_ref
    return p[TRUTH_TAU], p[TRUTH_K]
