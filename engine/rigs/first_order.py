"""The first-order rig: the paper's ETS model k/(tau s + 1), eq. (1), as a plant.

This is the estimator's own view of the rig (Sect. 2.3, Sim 1-3), so the EKF
can be checked against known values.  The plant is continuous in time and is
advanced under a zero-order hold on r, discretised exactly::

    a       = exp(-dt / tau_eff)
    y_{k+1} = a y_k + k (1 - a) r_k
    tau_eff = tau (1 + tau_amplitude_slope |y_k|)

``tau`` and ``k`` follow an optional schedule (plant changes mid-run, to show
adaptation).  There is no specimen: the force is 0 (plus the force
measurement noise added in ``engine.rigs.simulated``).

Layout
------
The kernels here see only this model's blocks of the rig arrays (the common
header -- time, dt, noise, quantisation -- lives in ``engine.rigs.simulated``).

state block (float64, length ``STATE_SIZE``):

====  ======  ==========================================
 0    ``Y``   plant output y at the current time, m
====  ======  ==========================================

par block (float64, length ``4 + 3 n``):

=========  ===========  ====================================================
 0         ``TAU``      time constant before any schedule change, s
 1         ``K``        gain before any schedule change, m/m
 2         ``SLOPE``    tau_amplitude_slope: relative growth of tau per m of |y|, 1/m
 3         ``N_STEPS``  number n of schedule steps
 4+3i      t_i          time of schedule step i, s (ascending)
 5+3i      tau_i        new tau from t_i on, s; NaN: unchanged
 6+3i      k_i          new k from t_i on; NaN: unchanged
=========  ===========  ====================================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import RigConfig

# state block
Y = 0
STATE_SIZE = 1

# par block
TAU = 0
K = 1
SLOPE = 2
N_STEPS = 3
SCHEDULE = 4          # first of the (t, tau, k) triples
SCHEDULE_STRIDE = 3

# A schedule step at t_s takes effect at the first step k with k dt >= t_s;
# this fraction of dt absorbs the rounding of k dt.
_TIME_TOLERANCE = 1e-6


def parameters(cfg: RigConfig, dt: float) -> np.ndarray:
    """The par block of a first-order rig.

    Parameters
    ----------
    cfg : RigConfig
        Uses ``tau`` (s), ``k``, ``tau_amplitude_slope`` (1/m) and
        ``schedule`` (each step's ``t`` in s, ``tau`` in s, ``k``).
    dt : float
        Control period, s (unused: the block does not depend on it).

    Returns
    -------
    numpy.ndarray
        float64 array laid out as in the module docstring; schedule steps
        sorted by time (steps with equal times keep their order).
    """
    steps = sorted(cfg.schedule, key=lambda s: s.t)
    p = np.empty(SCHEDULE + SCHEDULE_STRIDE * len(steps))
    p[TAU] = cfg.tau
    p[K] = cfg.k
    p[SLOPE] = cfg.tau_amplitude_slope
    p[N_STEPS] = len(steps)
    for i, step in enumerate(steps):
        j = SCHEDULE + SCHEDULE_STRIDE * i
        p[j] = step.t
        p[j + 1] = math.nan if step.tau is None else step.tau
        p[j + 2] = math.nan if step.k is None else step.k
    return p


def initial_state() -> np.ndarray:
    """The state block at rest: y = 0."""
    return np.zeros(STATE_SIZE)


def describe(cfg: RigConfig) -> str:
    """One line naming the plant, for the run metadata."""
    text = f"first-order k/(tau s + 1): tau = {cfg.tau:g} s, k = {cfg.k:g}"
    if cfg.tau_amplitude_slope > 0:
        text += f", tau grows {cfg.tau_amplitude_slope:g}/m of |y|"
    if cfg.schedule:
        text += f", {len(cfg.schedule)} scheduled change(s)"
    return text


@njit(cache=True, nogil=True)
def scheduled(p, t, dt):
    """Time constant and gain in force at time ``t``, before the amplitude effect.

    Parameters
    ----------
    p : numpy.ndarray
        par block.
    t : float
        Time, s.
    dt : float
        Control period, s (sets the rounding tolerance on schedule times).

    Returns
    -------
    tau : float
        Time constant, s.
    k : float
        Gain.
    """
    tau = p[TAU]
    k = p[K]
    for i in range(int(p[N_STEPS])):
        j = SCHEDULE + SCHEDULE_STRIDE * i
        if t < p[j] - _TIME_TOLERANCE * dt:
            break
        if not math.isnan(p[j + 1]):
            tau = p[j + 1]
        if not math.isnan(p[j + 2]):
            k = p[j + 2]
    return tau, k


@njit(cache=True, nogil=True)
def effective_tau(p, tau, y):
    """tau_eff = tau (1 + tau_amplitude_slope |y|), s, for the output y in m."""
    return tau * (1.0 + p[SLOPE] * abs(y))


@njit(cache=True, nogil=True)
def output(s, p):
    """True plant output before measurement: (y in m, specimen force F = 0 N)."""
    return s[Y], 0.0


@njit(cache=True, nogil=True)
def advance(s, p, r, t, dt):
    """Advance the plant from ``t`` to ``t + dt`` holding the command ``r`` (m).

    The exact zero-order-hold step of k/(tau s + 1) with tau and k frozen at
    their values at ``t`` (schedule, then amplitude effect of the current y).
    """
    tau, k = scheduled(p, t, dt)
    a = math.exp(-dt / effective_tau(p, tau, s[Y]))
    s[Y] = a * s[Y] + k * (1.0 - a) * r


@njit(cache=True, nogil=True)
def truth(s, p, t, dt, f_ref):
    """The plant's current (tau_eff in s, k); ``f_ref`` (Hz) is not needed here."""
    tau, k = scheduled(p, t, dt)
    return effective_tau(p, tau, s[Y]), k
