"""The control step and the runner that paces it.

One step k, in the order of DESIGN.md (paper Figs. 1-2):

    read        y_k, F_k from the rig
    estimate    EKF with (r_{k-1}, y_k), eqs. (5)-(18)         -> tau_hat, k_hat
    integrate   NS central difference with xg_dd_k and F_k     -> d_{k+1}
    compensate  eq. (19) with the estimates                    -> r_k (target for t_{k+1})
    write       r_k to the rig, held over [t_k, t_{k+1})
    publish     the step's telemetry row

``control_step`` is estimate -> integrate -> compensate -> publish on numbers
and arrays.  ``run_steps`` wraps it with read and write for the simulated
rigs and runs the whole run inside compiled code, paced in ``realtime`` mode
by busy-waiting on the monotonic clock, without the GIL.  Rows leave through
a ring buffer that the owner (``engine.run.Run``) drains: the loop never
waits on a consumer in realtime mode (a full ring aborts the run instead,
since a recording must not lose a step).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .clock import monotonic, wait_until
from .compensator import compensate
from .estimator import FROZEN, K_FLOOR, TAU_FLOOR, ekf_step
from .rigs.simulated import sim_read, sim_truth, sim_write
from .substructure import ns_step
from .telemetry import COL, N_FIELDS

# telemetry columns as plain ints, which the compiled code takes as constants
_FORCE = COL["F"]
_P_K = COL["P_k"]
_P_TAU = COL["P_tau"]
_P_Y = COL["P_y"]
_A_ABS = COL["a_abs"]
_D = COL["d"]
_INNOVATION = COL["innovation"]
_K_HAT = COL["k_hat"]
_K_TRUE = COL["k_true"]
_LATENESS = COL["lateness"]
_R = COL["r"]
_RTT = COL["rtt"]
_T = COL["t"]
_TAU_HAT = COL["tau_hat"]
_TAU_TRUE = COL["tau_true"]
_X_TOP = COL["x_top"]
_XG_DD = COL["xg_dd"]
_Y = COL["y"]

# loop_state layout
L_R_PREV = 0      # r_{k-1}: the command held over the interval that ends at t_k
L_D = 1           # d_k: the desired displacement for the current step
L_GUARDS = 2      # guard bits active after the previous step, to record changes only
L_OVERRUNS = 3    # realtime: steps that did not finish within their period
L_CONSEC = 4      # realtime: overruns in a row
L_STEPS = 5       # steps completed
L_END = 6         # why run_steps returned (END_* codes)
N_LOOP_STATE = 7

END_DONE, END_STOP, END_OVERRUNS, END_RING_FULL = 0, 1, 2, 3

# ring control (int64): [written, consumed, events_written]
RING_WRITTEN, RING_CONSUMED, RING_EVENTS = 0, 1, 2

# event codes: (code, value_a, value_b) rows in the event ring
EV_TAU_FLOOR, EV_TAU_FLOOR_OFF = 1, 2
EV_K_FLOOR, EV_K_FLOOR_OFF = 3, 4
EV_FROZEN, EV_FROZEN_OFF = 5, 6
EV_SATURATED, EV_SATURATED_OFF = 7, 8
EV_OVERRUN_ABORT = 9
EV_RING_FULL = 10
GUARD_SATURATED = 8  # beside the estimator's TAU_FLOOR=1, K_FLOOR=2, FROZEN=4


@njit(cache=True, nogil=True)
def _event(events, ctrl, k, code, a, b):
    n = ctrl[RING_EVENTS]
    if n < events.shape[0]:
        events[n, 0] = k
        events[n, 1] = code
        events[n, 2] = a
        events[n, 3] = b
    ctrl[RING_EVENTS] = n + 1


@njit(cache=True, nogil=True)
def _guard_events(events, ctrl, k, before, after, bit, on, off, a, b):
    if (after & bit) and not (before & bit):
        _event(events, ctrl, k, on, a, b)
    elif (before & bit) and not (after & bit):
        _event(events, ctrl, k, off, a, b)


@njit(cache=True, nogil=True)
def control_step(k, y, F, dt, xg_dd, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state,
                 comp_par, comp_state, loop_state, row, events, ctrl):
    """Estimate, integrate, compensate and publish for step k; returns r_k.

    ``xg_dd`` is this step's ground acceleration; ``d_in`` the prescribed d
    (length n+1) when there is no substructure (``ns_par`` empty)."""
    # estimate: eqs. (10)-(18) with (r_{k-1}, y_k)
    flags, innovation = ekf_step(ekf_x, ekf_P, ekf_par, loop_state[L_R_PREV], y)
    tau_hat = ekf_x[1]
    k_hat = ekf_x[2]
    # integrate: d_{k+1}
    if ns_par.shape[0] > 0:
        d_next, a_abs, x_top = ns_step(ns_par, ns_state, xg_dd, F)
    else:
        d_next = d_in[k + 1]
        a_abs = 0.0
        x_top = 0.0
    # compensate: eq. (19) (or a baseline), saturated to the stroke
    r, saturated = compensate(comp_par, comp_state, d_next, tau_hat, k_hat)
    # guard changes become events (the estimator's guards and the saturation)
    guards = flags
    if saturated:
        guards |= GUARD_SATURATED
    before = int(loop_state[L_GUARDS])
    if guards != before:
        _guard_events(events, ctrl, k, before, guards, TAU_FLOOR, EV_TAU_FLOOR, EV_TAU_FLOOR_OFF, tau_hat, k_hat)
        _guard_events(events, ctrl, k, before, guards, K_FLOOR, EV_K_FLOOR, EV_K_FLOOR_OFF, tau_hat, k_hat)
        _guard_events(events, ctrl, k, before, guards, FROZEN, EV_FROZEN, EV_FROZEN_OFF, y, innovation)
        _guard_events(events, ctrl, k, before, guards, GUARD_SATURATED, EV_SATURATED, EV_SATURATED_OFF, r, d_next)
        loop_state[L_GUARDS] = guards
    # publish
    row[_T] = k * dt
    row[_XG_DD] = xg_dd
    row[_D] = loop_state[L_D]
    row[_R] = r
    row[_Y] = y
    row[_FORCE] = F
    row[_TAU_HAT] = tau_hat
    row[_K_HAT] = k_hat
    row[_P_Y] = ekf_P[0, 0]
    row[_P_TAU] = ekf_P[1, 1]
    row[_P_K] = ekf_P[2, 2]
    row[_INNOVATION] = innovation
    row[_A_ABS] = a_abs
    row[_X_TOP] = x_top
    loop_state[L_R_PREV] = r
    loop_state[L_D] = d_next
    return r


@njit(cache=True, nogil=True)
def run_steps(k0, k1, dt, realtime, t_origin, max_consecutive_overruns, wait_for_ring,
              xg_dd, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state, comp_par, comp_state,
              rig_kind, rig_state, rig_par, rig_rng, loop_state, ring, events, ctrl, stop):
    """Steps k0..k1-1 on a simulated rig, entirely in compiled code.

    Row k goes to ``ring[k % len(ring)]``; ``ctrl[RING_WRITTEN]`` is advanced
    after each row.  When the ring is full the loop waits for the owner if
    ``wait_for_ring`` (fast mode) and ends with END_RING_FULL otherwise
    (realtime: the loop never waits on the disk).  ``stop[0] != 0`` ends the
    run before the next step.  Returns the number of steps completed."""
    cap = ring.shape[0]
    loop_state[L_END] = END_DONE
    for k in range(k0, k1):
        if stop[0] != 0:
            loop_state[L_END] = END_STOP
            return k
        while k - ctrl[RING_CONSUMED] >= cap:
            monotonic()  # an opaque call, so the counters are read afresh each time
            if not wait_for_ring:
                _event(events, ctrl, k, EV_RING_FULL, cap, 0.0)
                loop_state[L_END] = END_RING_FULL
                return k
            if stop[0] != 0:
                loop_state[L_END] = END_STOP
                return k
        row = ring[k % cap]
        release = t_origin + k * dt
        if realtime:
            start = wait_until(release)
        # read
        y, F = sim_read(rig_kind, rig_state, rig_par, rig_rng)
        tau_true, k_true = sim_truth(rig_kind, rig_state, rig_par)
        # estimate, integrate, compensate
        xg = xg_dd[k] if xg_dd.shape[0] > 0 else 0.0
        r = control_step(k, y, F, dt, xg, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state,
                         comp_par, comp_state, loop_state, row, events, ctrl)
        # write
        sim_write(rig_kind, rig_state, rig_par, rig_rng, r)
        row[_TAU_TRUE] = tau_true
        row[_K_TRUE] = k_true
        row[_RTT] = 0.0
        if realtime:
            end = monotonic()
            row[_LATENESS] = start - release
            if end - release > dt:
                loop_state[L_OVERRUNS] += 1
                loop_state[L_CONSEC] += 1
            else:
                loop_state[L_CONSEC] = 0
        else:
            row[_LATENESS] = 0.0
        # publish: the row is complete
        ctrl[RING_WRITTEN] = k + 1
        loop_state[L_STEPS] = k + 1
        if realtime and max_consecutive_overruns > 0 and loop_state[L_CONSEC] >= max_consecutive_overruns:
            _event(events, ctrl, k, EV_OVERRUN_ABORT, loop_state[L_CONSEC], loop_state[L_OVERRUNS])
            loop_state[L_END] = END_OVERRUNS
            return k + 1
    return k1


def new_ring(capacity: int, event_capacity: int = 4096):
    """Ring of telemetry rows, the event table, and the control counters."""
    return (np.zeros((capacity, N_FIELDS)), np.zeros((event_capacity, 4)),
            np.zeros(3, dtype=np.int64))
