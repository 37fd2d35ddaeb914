"""Compensators: the EADC of eq. (19) and the baselines it is compared with.

* ``eadc`` -- Gc(s) = (1/k_hat) (tau_hat s + 1) / (tau_hat s / alpha + 1), eq. (19),
  discretised with Tustin, coefficients refreshed from the current EKF
  estimates every step;
* ``model-based`` -- the same law with fixed, user-given tau and k (Carrion &
  Spencer, the paper's ref. [19]);
* ``polynomial`` -- third-order polynomial extrapolation of d over a fixed
  delay (Horiuchi et al., ref. [6]): the cubic through d at t, t - delay,
  t - 2 delay and t - 3 delay, evaluated at t + delay,
  r = 4 d(t) - 6 d(t - delay) + 4 d(t - 2 delay) - d(t - 3 delay), with the
  delay rounded to a whole number of steps;
* ``none`` -- r = d.

Every kind ends with the command saturated to the rig's stroke.  The kernel
``compensate`` is a pure function of arrays; ``make`` turns the config into
its code and parameters.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .config import CompensatorConfig

NONE, EADC, MODEL_BASED, POLYNOMIAL = 0, 1, 2, 3
KINDS = {"none": NONE, "eadc": EADC, "model-based": MODEL_BASED, "polynomial": POLYNOMIAL}

# par: kind, dt, alpha, tau_fixed, k_fixed, delay in steps, stroke
C_KIND, C_DT, C_ALPHA, C_TAU, C_K, C_DELAY_STEPS, C_STROKE = range(7)
# state: the last target d_{k-1} and unsaturated output r_{k-1} of the lead
# filter, whether they hold real values yet, the head of the polynomial's
# history of targets, then that history (3 delays + 1 targets)
S_D, S_R, S_PRIMED, S_HEAD = range(4)
N_HEADER = 4


def make(cfg: CompensatorConfig, dt: float, stroke: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameters and zeroed state for ``compensate``."""
    par = np.zeros(7)
    par[C_KIND] = KINDS[cfg.kind]
    par[C_DT] = dt
    par[C_ALPHA] = cfg.alpha
    par[C_TAU] = cfg.tau
    par[C_K] = cfg.k
    m = max(1, round(cfg.delay / dt))
    par[C_DELAY_STEPS] = m
    par[C_STROKE] = stroke
    history = 3 * m + 1 if cfg.kind == "polynomial" else 1
    return par, np.zeros(N_HEADER + history)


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
def compensate(par, state, d, tau_hat, k_hat):
    """Command r for the target d, with the estimates of this step.

    Returns (r, saturated): r already limited to +-stroke, saturated True when
    the limit acted.  The lead filter keeps its unsaturated output as state,
    so saturation does not wind it up."""
    kind = int(par[C_KIND])
    dt = par[C_DT]
    if kind == EADC:
        tau, k = tau_hat, k_hat
    else:
        tau, k = par[C_TAU], par[C_K]
    hist = state[N_HEADER:]
    size = hist.shape[0]
    if state[S_PRIMED] == 0.0:
        # start as if at rest on the first target: a history of zeros would
        # be a step from 0 to d, which the extrapolation and the lead filter
        # turn into a jump of the command
        state[S_D] = d
        state[S_R] = d / k
        hist[:] = d
        state[S_PRIMED] = 1.0
    if kind == NONE:
        r = d
    elif kind == POLYNOMIAL:
        m = int(par[C_DELAY_STEPS])
        head = (int(state[S_HEAD]) + 1) % size
        state[S_HEAD] = head
        hist[head] = d
        r = (4.0 * d - 6.0 * hist[(head - m) % size] + 4.0 * hist[(head - 2 * m) % size]
             - hist[(head - 3 * m) % size])
    else:
        b0, b1, a0, a1 = _tustin(tau, k, par[C_ALPHA], dt)
        r = (b0 * d + b1 * state[S_D] - a1 * state[S_R]) / a0
    state[S_D] = d
    state[S_R] = r
    stroke = par[C_STROKE]
    if r > stroke:
        return stroke, True
    if r < -stroke:
        return -stroke, True
    return r, False
