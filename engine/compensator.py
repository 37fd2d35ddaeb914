"""Compensators: the EADC of eq. (19) and the baselines it is compared with.

* ``eadc`` -- Gc(s) = (1/k_hat) (tau_hat s + 1) / (tau_hat s / alpha + 1), eq. (19),
  discretised with Tustin, coefficients refreshed from the current EKF
  estimates every step;
* ``model-based`` -- the same law with fixed, user-given tau and k (Carrion &
  Spencer, the paper's ref. [19]);
* ``polynomial`` -- third-order polynomial extrapolation of d over a fixed
  delay (Horiuchi et al., ref. [6]);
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

# par: kind, dt, alpha, tau_fixed, k_fixed, delay, stroke
C_KIND, C_DT, C_ALPHA, C_TAU, C_K, C_DELAY, C_STROKE = range(7)
# state: d history (d_k, d_{k-1}, d_{k-2}) and the filter's unsaturated output r_{k-1}
S_D0, S_D1, S_D2, S_R = range(4)
N_STATE = 4


def make(cfg: CompensatorConfig, dt: float, stroke: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameters and zeroed state for ``compensate``."""
    par = np.zeros(7)
    par[C_KIND] = KINDS[cfg.kind]
    par[C_DT] = dt
    par[C_ALPHA] = cfg.alpha
    par[C_TAU] = cfg.tau
    par[C_K] = cfg.k
    par[C_DELAY] = cfg.delay
    par[C_STROKE] = stroke
    return par, np.zeros(N_STATE)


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
def _lagrange3(n):
    """Weights of d_k, d_{k-1}, d_{k-2}, d_{k-3} for the cubic through them,
    evaluated n samples ahead (Horiuchi's extrapolation)."""
    return ((n + 1.0) * (n + 2.0) * (n + 3.0) / 6.0,
            -n * (n + 2.0) * (n + 3.0) / 2.0,
            n * (n + 1.0) * (n + 3.0) / 2.0,
            -n * (n + 1.0) * (n + 2.0) / 6.0)


@njit(cache=True, nogil=True)
def compensate(par, state, d, tau_hat, k_hat):
    """Command r for the target d, with the estimates of this step.

    Returns (r, saturated): r already limited to +-stroke, saturated True when
    the limit acted.  ``state`` keeps the last three d and the unsaturated
    filter output, so saturation does not wind the filter up."""
    kind = int(par[C_KIND])
    dt = par[C_DT]
    if kind == NONE:
        r = d
    elif kind == POLYNOMIAL:
        w0, w1, w2, w3 = _lagrange3(par[C_DELAY] / dt)
        r = w0 * d + w1 * state[S_D0] + w2 * state[S_D1] + w3 * state[S_D2]
    else:
        if kind == EADC:
            tau, k = tau_hat, k_hat
        else:
            tau, k = par[C_TAU], par[C_K]
        b0, b1, a0, a1 = _tustin(tau, k, par[C_ALPHA], dt)
        r = (b0 * d + b1 * state[S_D0] - a1 * state[S_R]) / a0
    state[S_D2] = state[S_D1]
    state[S_D1] = state[S_D0]
    state[S_D0] = d
    state[S_R] = r
    stroke = par[C_STROKE]
    if r > stroke:
        return stroke, True
    if r < -stroke:
        return -stroke, True
    return r, False
