"""Compensators: the EADC of eq. (19) and the baselines it is compared with.

* ``eadc`` -- Gc(s) = (1/k_hat) (tau_hat s + 1) / (tau_hat s / alpha + 1), eq. (19),
  discretised with Tustin, coefficients refreshed from the current EKF
  estimates every step.  The tau and k it uses follow tau_hat and k_hat at a
  bounded relative rate (``max_adapt_rate``, 1/s; 0: the estimates as they
  are, the paper's): a start-up transient or a burst of wrong estimates
  then moves the command's lead and gain slowly instead of at once, while
  steady estimates are used exactly (docs/adaptation.md);
  With ``inverse = "exact"`` the eadc inverts the EKF's own discrete model
  y_{k+1} = a y_k + b r_k exactly, one step ahead:

      r_k = (d_{k+1} - a d_k) / b

  with a = exp(-dt/tau), b = k (1 - a) for the exact (zero-order-hold)
  discretisation and a = 1 - dt/tau, b = k dt/tau for the forward one
  (eq. 3): the pole and gain the filter itself fits, so a forward tau_hat's
  dt/2 bias is no error of the inverse.  No derivative of a measured
  signal, no added pole, alpha unused.  d_{k+1} is the loop's target for
  t_{k+1}, known at step k; with ``target_ahead = false`` it is treated as
  unknown and extrapolated, d_{k+1} ~ 3 d_k - 3 d_{k-1} + d_{k-2}.
  ``feedback = "pi"`` adds u_k = Kp e_k + Ki sum(e dt) on e_k = d_k - y_k,
  Kp = feedback_speed / k, Ki = Kp / tau from the tau and k in force
  (IMC tuning of k / (tau s + 1) for a closed-loop time constant
  tau / feedback_speed), with |u| <= feedback_limit, |u_k - u_{k-1}| <=
  max_rate dt / 2, the command never taken by u beyond the command limit
  nor the model's predicted |r_k - y_{k+1}| beyond 0.9 max_error,
  and conditional integration (no integration where a bound or the stroke
  acts in the error's direction, nor while a saturation guard of the loop
  is on) against wind-up;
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
from .config import CompensatorConfig, field_value
from .estimator import DISCRETISATIONS, FORWARD

NONE, EADC, MODEL_BASED, POLYNOMIAL, ATS = 0, 1, 2, 3, 4
KINDS = {"none": NONE, "eadc": EADC, "model-based": MODEL_BASED, "polynomial": POLYNOMIAL, "ats": ATS}
# compensator kinds of several actuators, not kernels of this module: the
# maRTHS run builds them (engine.marths.run, trial.make_controller)
SEVERAL_ACTUATORS = ("coupled", "rls-fir")

# par: kind, dt, alpha, tau_fixed, k_fixed, delay in steps, stroke, length
# of the history in the state, the eadc's largest relative change of tau and
# k per step (max_adapt_rate dt; 0: none); the eadc's inverse (EQ19, EXACT),
# the estimator's discretisation (engine.estimator FORWARD, EXACT), 1 if
# d_{k+1} is known at step k, the feedback (FB_NONE, FB_PI), its speed, its
# bound (m), its largest change per step (m; inf: none), the command
# limit min(stroke, max_r) (m) and the predicted tracking error it may
# reach (ERROR_SHARE max_error, m); then the ATS block (``engine.ats``)
C_KIND, C_DT, C_ALPHA, C_TAU, C_K, C_DELAY_STEPS, C_STROKE, C_HISTORY, C_ADAPT_STEP = range(9)
C_INVERSE, C_METHOD, C_AHEAD, C_FEEDBACK, C_FB_SPEED, C_FB_LIMIT, C_FB_STEP, C_CMD_LIMIT, C_ERR_LIMIT = range(9, 18)
N_PAR = 18
# of the tracking-error interlock, the part the feedback may use by the
# model's prediction of y_{k+1}: the rest is left for what the model misses
ERROR_SHARE = 0.9
EQ19, EXACT = 0, 1
INVERSES = {"eq19": EQ19, "exact": EXACT}
FB_NONE, FB_PI = 0, 1
FEEDBACKS = {"none": FB_NONE, "pi": FB_PI}
# state: the last target d_{k-1} and unsaturated output r_{k-1} of the lead
# filter, whether they hold real values yet, the head of the polynomial's
# history of targets, the tau and k in force (eadc: after the rate limit),
# the two targets before d_{k-1} (the exact inverse's extrapolation), the
# feedback's integral of the error (m s) and its last term (m), whether the
# last command was at the stroke (+1 / -1, 0: not); then the polynomial's
# history (3 delays + 1 targets); then the ATS block
S_D, S_R, S_PRIMED, S_HEAD, S_TAU, S_K, S_D1, S_D2, S_I, S_U, S_SAT = range(11)
N_HEADER = 11


def make(cfg: CompensatorConfig, dt: float, stroke: float, discretisation: str = "forward",
         max_r: float | None = None, max_rate: float | None = None,
         max_error: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Parameters and zeroed state for ``compensate``.

    ``discretisation``: the estimator's (``estimator.discretisation``), whose
    model the exact inverse inverts; ``max_r`` (m), ``max_rate`` (m/s) and
    ``max_error`` (m) the rig's interlocks (``rig.safety``; None: the
    stroke, no rate limit, 0.25 stroke), which bound the feedback."""
    # a kind fills the slots of the fields it has; the others keep their
    # defaults, which its branch of ``compensate`` never reads
    def v(name):
        return field_value(cfg, name)

    m = max(1, round(v("delay") / dt))
    history = _HISTORY.get(cfg.kind, lambda m: 1)(m)
    par = np.zeros(N_PAR)
    par[C_KIND] = KINDS[cfg.kind]
    par[C_DT] = dt
    par[C_ALPHA] = v("alpha")
    par[C_TAU] = v("tau")
    par[C_K] = v("k")
    par[C_DELAY_STEPS] = m
    par[C_STROKE] = stroke
    par[C_HISTORY] = history
    par[C_ADAPT_STEP] = v("max_adapt_rate") * dt
    par[C_INVERSE] = INVERSES[v("inverse")]
    par[C_METHOD] = DISCRETISATIONS[discretisation]
    par[C_AHEAD] = 1.0 if v("target_ahead") else 0.0
    par[C_FEEDBACK] = FEEDBACKS[v("feedback")]
    par[C_FB_SPEED] = v("feedback_speed")
    par[C_FB_LIMIT] = v("feedback_limit")
    # the feedback may use half the command-rate interlock's budget, so it
    # alone can never trip it
    par[C_FB_STEP] = np.inf if max_rate is None else 0.5 * max_rate * dt
    par[C_CMD_LIMIT] = stroke if max_r is None else min(stroke, max_r)
    par[C_ERR_LIMIT] = ERROR_SHARE * (0.25 * stroke if max_error is None else max_error)
    state = np.zeros(N_HEADER + history)
    blocks = _BLOCKS.get(cfg.kind)
    if blocks is not None:
        block, block_state = blocks(cfg, dt)
        par = np.concatenate((par, block))
        state = np.concatenate((state, block_state))
    return par, state


def _ats_blocks(cfg: CompensatorConfig, dt: float) -> tuple[np.ndarray, np.ndarray]:
    block = ats.parameters(cfg, dt)
    return block, ats.initial_state(block)


# compensator kind -> the targets its state keeps, from the delay in steps (not listed: 1)
_HISTORY = {"polynomial": lambda m: 3 * m + 1}
# compensator kind -> its own par and state blocks after the shared ones (not listed: none)
_BLOCKS = {"ats": _ats_blocks}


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
def compensate(par, state, d, y, tau_hat, k_hat, rig_saturated=False):
    """Command r for the target d (m), with the measurement y (m) and the
    estimates of this step; ``rig_saturated``: a saturation guard of the
    loop is on (the rig cannot follow), so the feedback does not integrate.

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
        state[S_D1] = d
        state[S_D2] = d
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
    elif kind == EADC and par[C_INVERSE] == EXACT:
        if par[C_AHEAD] != 0.0:
            d_next = d
        else:
            # d_{k+1} not known yet: the quadratic through d_k, d_{k-1}, d_{k-2}
            d_next = 3.0 * state[S_D] - 3.0 * state[S_D1] + state[S_D2]
        r = exact_inverse(d_next, state[S_D], tau, k, dt, int(par[C_METHOD]))
    else:
        b0, b1, a0, a1 = _tustin(tau, k, par[C_ALPHA], dt)
        r = (b0 * d + b1 * state[S_D] - a1 * state[S_R]) / a0
    if kind == EADC and par[C_FEEDBACK] == FB_PI:
        r = _add_feedback(par, state, r, y, tau, k, dt, rig_saturated)
    state[S_D2] = state[S_D1]
    state[S_D1] = state[S_D]
    state[S_D] = d
    state[S_R] = r
    stroke = par[C_STROKE]
    saturated = True
    state[S_SAT] = 0.0
    if r > stroke:
        r = stroke
        state[S_SAT] = 1.0
    elif r < -stroke:
        r = -stroke
        state[S_SAT] = -1.0
    else:
        saturated = False
    if kind == ATS:
        state[N_HEADER + size + ats.U_PREV] = r
    return r, saturated


@njit(cache=True, nogil=True)
def exact_inverse(d_next, d, tau, k, dt, method):
    """r_k = (d_{k+1} - a d_k) / b: the command that takes the first-order
    model y_{k+1} = a y_k + b r_k from y_k = d_k to d_{k+1} in one step, with
    a and b of the estimator's discretisation (eq. 3 for FORWARD, the
    zero-order hold for EXACT) at this tau (s) and k."""
    a, b = _pole_and_gain(tau, k, dt, method)
    return (d_next - a * d) / b


@njit(cache=True, nogil=True)
def _pole_and_gain(tau, k, dt, method):
    """(a, b) of the EKF's model y_k+1 = a y_k + b r_k in its discretisation."""
    if method == FORWARD:
        return 1.0 - dt / tau, k * dt / tau
    a = np.exp(-dt / tau)
    return a, k * (1.0 - a)


@njit(cache=True, nogil=True)
def pi_gains(tau, k, speed):
    """(Kp, Ki in 1/s) of the feedback: IMC tuning of k / (tau s + 1) for a
    closed-loop time constant tau / speed, C(s) = (tau s + 1) / (k (tau / speed) s)."""
    kp = speed / k
    return kp, kp / tau


@njit(cache=True, nogil=True)
def _add_feedback(par, state, r_ff, y, tau, k, dt, rig_saturated):
    """The feedforward command r_ff plus the bounded PI term on e = d_k - y_k (m).

    The term u is kept within +-feedback_limit, never takes the command
    beyond the command limit, nor the tracking error the model predicts for
    the next sample, |r_k - y_k+1| with y_k+1 = a y_k + b r_k, beyond
    ERROR_SHARE of the interlock's max_error (nor either further beyond
    than r_ff alone), and changes by at most C_FB_STEP a step except where
    those bounds take it back towards zero.  The integral grows only where none
    of these bounds, nor the stroke at the last step, acts in the error's
    direction, and not while the rig reports that it cannot follow
    (conditional integration: no wind-up)."""
    e = state[S_D] - y
    kp, ki = pi_gains(tau, k, par[C_FB_SPEED])
    limit = par[C_FB_LIMIT]
    integral = state[S_I]
    sat = state[S_SAT]
    if not (rig_saturated or (sat > 0.0 and e > 0.0) or (sat < 0.0 and e < 0.0)):
        integral += e * dt
    # the integral alone never holds more than the bound
    top = limit / ki
    if integral > top:
        integral = top
    elif integral < -top:
        integral = -top
    u_free = kp * e + ki * integral
    # the safety bounds, an interval that always holds u = 0: the bound,
    # the command limit, the predicted tracking error r - y_k+1 =
    # (1 - b) r - a y_k (base: at u = 0)
    cmd = par[C_CMD_LIMIT]
    lo = max(-limit, min(-cmd, r_ff) - r_ff)
    hi = min(limit, max(cmd, r_ff) - r_ff)
    a, b = _pole_and_gain(tau, k, dt, int(par[C_METHOD]))
    c = 1.0 - b
    if c > 0.0:
        base = c * r_ff - a * y
        room = max(par[C_ERR_LIMIT], abs(base))
        lo = max(lo, (-room - base) / c)
        hi = min(hi, (room - base) / c)
    # then the rate: within half the budget of the last term, except where
    # the safety bounds move it back towards zero faster
    step = par[C_FB_STEP]
    u_prev = state[S_U]
    u = min(max(u_free, max(lo, u_prev - step)), min(hi, u_prev + step))
    u = min(max(u, lo), hi)
    if u != u_free and (u - u_free) * e < 0.0:
        integral = state[S_I]   # a bound acts against the error: do not integrate
    state[S_I] = integral
    state[S_U] = u
    return r_ff + u


@njit(cache=True, nogil=True)
def feedback_term(par, state):
    """The feedback's term u (m) of the last command; 0 where there is none."""
    return state[S_U]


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
    """The tau (s) and k eq. (19) or the exact inverse used at the last step:
    eadc after the rate limit, model-based its fixed ones; NaN for the other
    kinds."""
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
