"""Compensators: the EADC of eq. (19) and the baselines it is compared with.

* ``eadc`` -- Gc(s) = (1/k_hat) (tau_hat s + 1) / (tau_hat s / alpha + 1), eq. (19),
  discretised with Tustin, coefficients refreshed from the current EKF
  estimates every step.  The tau and k it uses follow tau_hat and k_hat at a
  bounded relative rate (``max_adapt_rate``, 1/s; 0: the estimates as they
  are, the paper's): a start-up transient or a burst of wrong estimates
  then moves the command's lead and gain slowly instead of at once, while
  steady estimates are used exactly (docs/adaptation.md);
* ``model-based`` -- the same law with fixed, user-given tau and k (Carrion &
  Spencer, the paper's ref. [19]);
* ``polynomial`` -- third-order polynomial extrapolation of d over a fixed
  delay (Horiuchi et al., ref. [6]): the cubic through d at t, t - delay,
  t - 2 delay and t - 3 delay, evaluated at t + delay,
  r = 4 d(t) - 6 d(t - delay) + 4 d(t - 2 delay) - d(t - 3 delay), with the
  delay rounded to a whole number of steps;
* ``ats`` -- the adaptive time series compensator (Chae et al. 2013),
  r = a0 d + a1 d' + a2 d'' with a0, a1, a2 identified on line from the
  commands sent and the measured y (``engine.ats``);
* ``none`` -- r = d.

Every kind ends with the command saturated to the rig's stroke.  The kernel
``compensate`` is a pure function of arrays; ``make`` turns the config into
its code and parameters.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import ats
from .config import CompensatorConfig

NONE, EADC, MODEL_BASED, POLYNOMIAL, ATS = 0, 1, 2, 3, 4
KINDS = {"none": NONE, "eadc": EADC, "model-based": MODEL_BASED, "polynomial": POLYNOMIAL, "ats": ATS}

# par: kind, dt, alpha, tau_fixed, k_fixed, delay in steps, stroke, length
# of the history in the state, the eadc's largest relative change of tau and
# k per step (max_adapt_rate dt; 0: none); then the ATS block (``engine.ats``)
C_KIND, C_DT, C_ALPHA, C_TAU, C_K, C_DELAY_STEPS, C_STROKE, C_HISTORY, C_ADAPT_STEP = range(9)
N_PAR = 9
# state: the last target d_{k-1} and unsaturated output r_{k-1} of the lead
# filter, whether they hold real values yet, the head of the polynomial's
# history of targets, the tau and k in force (eadc: after the rate limit),
# then the polynomial's history (3 delays + 1 targets); then the ATS block
S_D, S_R, S_PRIMED, S_HEAD, S_TAU, S_K = range(6)
N_HEADER = 6


def make(cfg: CompensatorConfig, dt: float, stroke: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameters and zeroed state for ``compensate``."""
    m = max(1, round(cfg.delay / dt))
    history = 3 * m + 1 if cfg.kind == "polynomial" else 1
    par = np.zeros(N_PAR)
    par[C_KIND] = KINDS[cfg.kind]
    par[C_DT] = dt
    par[C_ALPHA] = cfg.alpha
    par[C_TAU] = cfg.tau
    par[C_K] = cfg.k
    par[C_DELAY_STEPS] = m
    par[C_STROKE] = stroke
    par[C_HISTORY] = history
    par[C_ADAPT_STEP] = cfg.max_adapt_rate * dt
    state = np.zeros(N_HEADER + history)
    if cfg.kind == "ats":
        block = ats.parameters(cfg, dt)
        par = np.concatenate((par, block))
        state = np.concatenate((state, ats.initial_state(block)))
    return par, state


def tustin_coefficients(tau: float, k: float, alpha: float, dt: float):
    """Eq. (19) with s = (2/dt)(z - 1)/(z + 1): Gc(z) = (b0 + b1 z^-1) / (a0 + a1 z^-1)."""
    return _tustin(tau, k, alpha, dt)


@njit(cache=True, nogil=True)
def _tustin(tau, k, alpha, dt):
    c = 2.0 * tau / dt
    b0 = (1.0 + c) / k
    b1 = (1.0 - c) / k
    a0 = 1.0 + c / alpha
    a1 = 1.0 - c / alpha
    return b0, b1, a0, a1


@njit(cache=True, nogil=True)
def compensate(par, state, d, y, tau_hat, k_hat):
    """Command r for the target d (m), with the measurement y (m) and the
    estimates of this step.

    Returns (r, saturated): r already limited to +-stroke, saturated True when
    the limit acted.  The lead filter keeps its unsaturated output as state,
    so saturation does not wind it up; ATS identifies from the command as
    sent (saturated)."""
    kind = int(par[C_KIND])
    dt = par[C_DT]
    if kind == EADC:
        tau, k = tau_hat, k_hat
    else:
        tau, k = par[C_TAU], par[C_K]
    size = int(par[C_HISTORY])
    hist = state[N_HEADER:N_HEADER + size]
    if state[S_PRIMED] == 0.0:
        # start as if at rest on the first target: a history of zeros would
        # be a step from 0 to d, which the extrapolation and the lead filter
        # turn into a jump of the command
        state[S_D] = d
        state[S_R] = d / k
        hist[:] = d
        state[S_TAU] = tau
        state[S_K] = k
        state[S_PRIMED] = 1.0
    step = par[C_ADAPT_STEP]
    if kind == EADC and step > 0.0:
        # the estimates, followed at a relative rate of at most max_adapt_rate
        # (symmetric in log: up by 1 + step, down by 1 / (1 + step))
        tau = _follow(state[S_TAU], tau, step)
        k = _follow(state[S_K], k, step)
    state[S_TAU] = tau
    state[S_K] = k
    if kind == NONE:
        r = d
    elif kind == POLYNOMIAL:
        m = int(par[C_DELAY_STEPS])
        head = (int(state[S_HEAD]) + 1) % size
        state[S_HEAD] = head
        hist[head] = d
        r = (4.0 * d - 6.0 * hist[(head - m) % size] + 4.0 * hist[(head - 2 * m) % size]
             - hist[(head - 3 * m) % size])
    elif kind == ATS:
        r = ats.command(par[N_PAR:], state[N_HEADER + size:], d, y)
    else:
        b0, b1, a0, a1 = _tustin(tau, k, par[C_ALPHA], dt)
        r = (b0 * d + b1 * state[S_D] - a1 * state[S_R]) / a0
    state[S_D] = d
    state[S_R] = r
    stroke = par[C_STROKE]
    saturated = True
    if r > stroke:
        r = stroke
    elif r < -stroke:
        r = -stroke
    else:
        saturated = False
    if kind == ATS:
        state[N_HEADER + size + ats.U_PREV] = r
    return r, saturated


@njit(cache=True, nogil=True)
def _follow(current, target, step):
    """``target`` clipped to [current / (1 + step), current (1 + step)]."""
    up = current * (1.0 + step)
    if target > up:
        return up
    down = current / (1.0 + step)
    if target < down:
        return down
    return target


@njit(cache=True, nogil=True)
def in_force(par, state):
    """The tau (s) and k eq. (19) used at the last step: eadc after the rate
    limit, model-based its fixed ones; NaN for the other kinds."""
    kind = int(par[C_KIND])
    if kind != EADC and kind != MODEL_BASED:
        return np.nan, np.nan
    return state[S_TAU], state[S_K]


@njit(cache=True, nogil=True)
def coefficients(par, state):
    """The ATS coefficients (a0, a1 in s, a2 in s^2) in force; NaN for the other kinds."""
    if int(par[C_KIND]) != ATS:
        return np.nan, np.nan, np.nan
    a = N_HEADER + int(par[C_HISTORY]) + ats.A
    return state[a], state[a + 1], state[a + 2]
