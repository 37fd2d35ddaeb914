"""The control step and the runner that paces it.

One step k, in the order of DESIGN.md (paper Figs. 1-2):

    read        y_k, F_k from the rig
    check       the reading against the rig's interlocks (engine.safety)
    estimate    EKF with (r_{k-1}, y_k), eqs. (5)-(18)         -> tau_hat, k_hat
    integrate   NS central difference with xg_dd_k and F_k     -> d_{k+1}
    compensate  eq. (19) with the estimates                    -> r_k (target for t_{k+1})
    check       the command against the interlocks
    write       r_k to the rig, held over [t_k, t_{k+1})
    publish     the step's telemetry row

``control_step`` is estimate -> integrate -> compensate -> publish on numbers
and arrays.  ``guarded_step`` puts the interlocks of ``engine.safety``
around it (check the reading, then the command) and, once the run is in
its safe state, publishes the safe state's steps instead (``safe_step``:
hold the last command, ramp to rest; the estimates stay frozen).
``run_steps`` wraps that with read and write for the simulated rigs and
runs the whole run inside compiled code, paced in ``realtime`` mode by
busy-waiting on the monotonic clock, without the GIL; ``engine.run.Run``
does the same in Python around ``guarded_step`` for a rig that lives in
Python (the network rig).  Rows leave through a ring buffer that the owner
drains: the loop never waits on a consumer in realtime mode (a full ring
ends the run through the safe state instead, since a recording must not
lose a step).

How a run ends (``loop_state[L_END]``): the last step (END_DONE), or the
last step of the safe state, entered at step ``loop_state[L_SAFE_K0]`` for
a stop request (END_STOP), an interlock trip (END_TRIP, the trip in
``L_TRIP``/``L_TRIP_A``/``L_TRIP_B``), too many overruns in a row
(END_OVERRUNS) or a full ring (END_RING_FULL).  END_NETWORK is set by the
Python loop when the rig cannot be reached any more (no safe state is
possible then).  ``stop[0] = STOP_REQUEST`` asks for the safe state at the
next step; ``STOP_ABANDON`` (the owner is gone) ends at once.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .clock import monotonic, wait_until
from .compensator import coefficients, compensate
from .estimator import FROZEN, K_FLOOR, TAU_FLOOR, ekf_step
from .safety import REST, TRIP_NONE, check_command, check_reading, ramp_steps, safe_command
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
_A0 = COL["a0"]
_A1 = COL["a1"]
_A2 = COL["a2"]

# loop_state layout
L_R_PREV = 0      # r_{k-1}: the command held over the interval that ends at t_k
L_D = 1           # d_k: the desired displacement for the current step
L_GUARDS = 2      # guard bits active after the previous step, to record changes only
L_OVERRUNS = 3    # realtime: steps that did not finish within their period
L_CONSEC = 4      # realtime: overruns in a row
L_STEPS = 5       # steps completed
L_END = 6         # why the run ended (END_* codes)
L_SAFE = 7        # 1 once the run is in its safe state
L_SAFE_K0 = 8     # first step of the safe state
L_HOLD = 9        # the command held by the safe state, m
L_RAMP = 10       # steps of the safe state's ramp
L_TRIP = 11       # the interlock trip (engine.safety TRIP_* code), 0: none
L_TRIP_A = 12     # its values (engine.safety.TRIP_TEXT)
L_TRIP_B = 13
N_LOOP_STATE = 14

END_DONE, END_STOP, END_OVERRUNS, END_RING_FULL, END_TRIP, END_NETWORK = 0, 1, 2, 3, 4, 5
STOP_REQUEST, STOP_ABANDON = 1, 2   # values of stop[0]

# ring control (int64): [written, consumed, events_written]
RING_WRITTEN, RING_CONSUMED, RING_EVENTS = 0, 1, 2

# event codes: (code, value_a, value_b) rows in the event ring
EV_TAU_FLOOR, EV_TAU_FLOOR_OFF = 1, 2
EV_K_FLOOR, EV_K_FLOOR_OFF = 3, 4
EV_FROZEN, EV_FROZEN_OFF = 5, 6
EV_SATURATED, EV_SATURATED_OFF = 7, 8
EV_OVERRUN_ABORT = 9
EV_RING_FULL = 10
EV_SAFE_STATE = 11      # values: r_hold, rest position
EV_SAFE_DONE = 12       # values: r (the rest position), y
EV_TRIP = 20            # + engine.safety TRIP_* code; values as TRIP_TEXT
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
    r, saturated = compensate(comp_par, comp_state, d_next, y, tau_hat, k_hat)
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
    row[_A0], row[_A1], row[_A2] = coefficients(comp_par, comp_state)
    loop_state[L_R_PREV] = r
    loop_state[L_D] = d_next
    return r


@njit(cache=True, nogil=True)
def enter_safe_state(k, cause, safety_par, dt, loop_state, events, ctrl):
    """Put the run into its safe state from step k on, for the END_* ``cause``:
    hold the last command sent, then ramp to rest.  Does nothing if the run
    is in its safe state already."""
    if loop_state[L_SAFE] != 0:
        return
    r_hold = loop_state[L_R_PREV]
    loop_state[L_SAFE] = 1.0
    loop_state[L_SAFE_K0] = k
    loop_state[L_HOLD] = r_hold
    loop_state[L_RAMP] = ramp_steps(safety_par, r_hold, dt)
    loop_state[L_END] = cause
    _event(events, ctrl, k, EV_SAFE_STATE, r_hold, safety_par[REST])


@njit(cache=True, nogil=True)
def safe_step(k, y, F, dt, ekf_x, ekf_P, safety_par, loop_state, row, events, ctrl):
    """Step k of the safe state: the hold or the ramp command, and the row.

    The estimates stay frozen at their last values; d, xg_dd, the innovation
    and the substructure's outputs are NaN (the test is over).  Returns
    (r_k, done), done on the step that commands the rest position."""
    r, done = safe_command(safety_par, k - loop_state[L_SAFE_K0], loop_state[L_HOLD], loop_state[L_RAMP])
    row[_T] = k * dt
    row[_XG_DD] = np.nan
    row[_D] = np.nan
    row[_R] = r
    row[_Y] = y
    row[_FORCE] = F
    row[_TAU_HAT] = ekf_x[1]
    row[_K_HAT] = ekf_x[2]
    row[_P_Y] = ekf_P[0, 0]
    row[_P_TAU] = ekf_P[1, 1]
    row[_P_K] = ekf_P[2, 2]
    row[_INNOVATION] = np.nan
    row[_A_ABS] = np.nan
    row[_X_TOP] = np.nan
    loop_state[L_R_PREV] = r
    if done:
        _event(events, ctrl, k, EV_SAFE_DONE, r, y)
    return r, done


@njit(cache=True, nogil=True)
def guarded_step(k, y, F, dt, xg_dd, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state, comp_par, comp_state,
                 safety_par, loop_state, row, events, ctrl):
    """Step k between read and write, interlocks included; returns (r_k, done).

    check the reading -> estimate, integrate, compensate (``control_step``)
    -> check the command.  A trip records an event (EV_TRIP + code), keeps
    the tripped command from being sent and makes this step the first of the
    safe state; in the safe state the step is ``safe_step``.  ``done``: the
    safe state is complete, the run ends after this step."""
    if loop_state[L_SAFE] == 0:
        r_prev = loop_state[L_R_PREV]
        code, a, b = check_reading(safety_par, y, F, r_prev)
        if code == TRIP_NONE:
            xg = xg_dd[k] if xg_dd.shape[0] > 0 else 0.0
            r = control_step(k, y, F, dt, xg, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state,
                             comp_par, comp_state, loop_state, row, events, ctrl)
            code, a, b = check_command(safety_par, r, r_prev, dt)
            if code == TRIP_NONE:
                return r, False
            loop_state[L_R_PREV] = r_prev  # the tripped command is never sent
        _event(events, ctrl, k, EV_TRIP + code, a, b)
        loop_state[L_TRIP] = code
        loop_state[L_TRIP_A] = a
        loop_state[L_TRIP_B] = b
        enter_safe_state(k, END_TRIP, safety_par, dt, loop_state, events, ctrl)
    return safe_step(k, y, F, dt, ekf_x, ekf_P, safety_par, loop_state, row, events, ctrl)


@njit(cache=True, nogil=True)
def ring_full(k, capacity, safety_par, dt, loop_state, events, ctrl):
    """The ring has no room for step k in realtime: record it and enter the safe state."""
    if loop_state[L_SAFE] == 0:
        _event(events, ctrl, k, EV_RING_FULL, capacity, 0.0)
        enter_safe_state(k, END_RING_FULL, safety_par, dt, loop_state, events, ctrl)


@njit(cache=True, nogil=True)
def count_overrun(k, release, end, dt, max_consecutive_overruns, safety_par, loop_state, events, ctrl):
    """Realtime bookkeeping after step k released at ``release`` and finished
    at ``end`` (monotonic s): count an overrun (the step took longer than
    dt from its release), and enter the safe state from the next step after
    ``max_consecutive_overruns`` in a row (0: never)."""
    if end - release > dt:
        loop_state[L_OVERRUNS] += 1
        loop_state[L_CONSEC] += 1
    else:
        loop_state[L_CONSEC] = 0
    if max_consecutive_overruns > 0 and loop_state[L_SAFE] == 0 \
            and loop_state[L_CONSEC] >= max_consecutive_overruns:
        _event(events, ctrl, k, EV_OVERRUN_ABORT, loop_state[L_CONSEC], loop_state[L_OVERRUNS])
        enter_safe_state(k + 1, END_OVERRUNS, safety_par, dt, loop_state, events, ctrl)


@njit(cache=True, nogil=True)
def run_steps(k0, k1, dt, realtime, t_origin, max_consecutive_overruns, wait_for_ring,
              xg_dd, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state, comp_par, comp_state,
              rig_kind, rig_state, rig_par, rig_rng, safety_par, loop_state, ring, events, ctrl, stop):
    """Steps k0..k1-1 on a simulated rig, then the safe state if one began,
    entirely in compiled code.

    Row k goes to ``ring[k % len(ring)]``; ``ctrl[RING_WRITTEN]`` is advanced
    after each row.  When the ring is full the loop waits for the owner if
    ``wait_for_ring`` (fast mode) or in the safe state, and enters the safe
    state otherwise (realtime: the test never waits on the disk).
    ``stop[0] = STOP_REQUEST`` enters the safe state at the next step.  The
    safe state is paced in realtime mode with at least dt between steps.
    Returns the number of steps completed."""
    cap = ring.shape[0]
    loop_state[L_END] = END_DONE
    k = k0
    last_start = -1e300
    while True:
        if stop[0] >= STOP_ABANDON:
            return k
        if loop_state[L_SAFE] == 0:
            if k >= k1:
                return k
            if stop[0] != 0:
                enter_safe_state(k, END_STOP, safety_par, dt, loop_state, events, ctrl)
        while k - ctrl[RING_CONSUMED] >= cap:
            monotonic()  # an opaque call, so the counters are read afresh each time
            if stop[0] >= STOP_ABANDON:
                return k
            if not wait_for_ring:
                ring_full(k, cap, safety_par, dt, loop_state, events, ctrl)
        row = ring[k % cap]
        release = t_origin + k * dt
        start = 0.0
        if realtime:
            if loop_state[L_SAFE] != 0:
                release = max(release, last_start + dt)
            start = wait_until(release)
            last_start = start
        # read
        y, F = sim_read(rig_kind, rig_state, rig_par, rig_rng)
        tau_true, k_true = sim_truth(rig_kind, rig_state, rig_par)
        # check, estimate, integrate, compensate, check (or the safe state's command)
        r, done = guarded_step(k, y, F, dt, xg_dd, d_in, ekf_x, ekf_P, ekf_par, ns_par, ns_state,
                               comp_par, comp_state, safety_par, loop_state, row, events, ctrl)
        # write
        sim_write(rig_kind, rig_state, rig_par, rig_rng, r)
        row[_TAU_TRUE] = tau_true
        row[_K_TRUE] = k_true
        row[_RTT] = 0.0
        row[_LATENESS] = start - release if realtime else 0.0
        # publish: the row is complete
        ctrl[RING_WRITTEN] = k + 1
        loop_state[L_STEPS] = k + 1
        if done:
            return k + 1
        if realtime:
            count_overrun(k, release, monotonic(), dt, max_consecutive_overruns, safety_par,
                          loop_state, events, ctrl)
        k += 1


def new_ring(capacity: int, event_capacity: int = 4096):
    """Ring of telemetry rows, the event table, and the control counters."""
    return (np.zeros((capacity, N_FIELDS)), np.zeros((event_capacity, 4)),
            np.zeros(3, dtype=np.int64))
