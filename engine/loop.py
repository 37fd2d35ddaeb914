"""The control step and the one skeleton that paces it, for every rig.

One step k, in the order of DESIGN.md (paper Figs. 1-2):

    read        y_k, F_k from the rig (and whether it could follow)
    check       the reading against the rig's interlocks (engine.safety)
    estimate    EKF with (r_{k-1}, y_k), eqs. (5)-(18)         -> tau_hat, k_hat
                (tau and k held where the rig was saturated)
    integrate   NS central difference with xg_dd_k and F_k     -> d_{k+1}
    compensate  eq. (19) with the estimates                    -> r_k (target for t_{k+1})
    check       the command against the interlocks
    write       r_k to the rig, held over [t_k, t_{k+1})
    publish     the step's telemetry row

``control_step`` is estimate -> integrate -> compensate -> publish on numbers
and arrays.

Saturation.  The EKF learns tau and k only where the rig is the linear
first-order system of eq. (1) (docs/adaptation.md).  Three signs say it is
not, each a guard bit of the step (the row's ``guards``) and an event:
the command r_{k-1} was at the stroke (GUARD_SATURATED), the rig reports
that its valve was at the limit during the last step (GUARD_RIG_SATURATED,
``engine.rigs.compiled.rig_saturated``), or the command asks the model for
more velocity than the actuator has, |k_hat r_{k-1} - y_k| / tau_hat >
``rig.max_velocity`` (GUARD_VELOCITY).  A bit stays on for
``estimator.saturation_hold`` after its cause ends; while any is on (and
``estimator.hold_on_saturation``), the EKF updates y only (``ekf_step``'s
``hold``), so tau_hat and k_hat keep the values from before.  In the safe
state the estimator does not run at all.  ``guarded_step`` puts the interlocks around it and, once the
run is in its safe state, publishes the safe state's steps instead
(``safe_step``: hold the last command, ramp to rest; estimates frozen).

The skeleton around the step exists once: ``begin_step`` (stop requests, the
ring's room, pacing) and ``end_step`` (the row published, overruns, the
real-time watchdog, the schedule).  ``run_steps`` is that skeleton with the
rig's read and write for every rig the compiled code can drive
(``engine.rigs.compiled``: the simulated rigs and the network rig), the
whole run inside compiled code without the GIL; ``engine.run.steps`` calls the same
three pieces from a thin Python loop for a rig written in Python.

Realtime pacing.  Step k is released at ``loop.state[L_NEXT]`` and the loop
busy-waits for it on CLOCK_MONOTONIC.  Time is never compressed: a step that
starts more than dt/2 late re-anchors the schedule at its own start (the
next release is dt after it), so a stall of the machine stretches the test
instead of being replayed as a burst of steps, which a physical specimen
would feel as a velocity spike.  Two steps therefore never start less than
dt/2 apart; the time the schedule moved is the run's ``stretched_s``.  A
late step still counts: an overrun is a step that ended more than dt after
its release.  The watchdog enters the safe state after
``max_consecutive_overruns`` in a row, or when more than
``max_overrun_fraction`` of the steps of one window (``P_WINDOW`` steps)
overran.

Rows leave through a ring buffer that the owner drains: the loop never waits
on a consumer in realtime mode (a full ring ends the run through the safe
state instead, since a recording must not lose a step).

How a run ends (``loop.state[L_END]``): the last step (END_DONE), or the
last step of the safe state, entered at step ``L_SAFE_K0`` for a stop
request (END_STOP), an emergency stop (END_EMERGENCY), an interlock trip
(END_TRIP, the trip in ``L_TRIP``/``L_TRIP_A``/``L_TRIP_B``), too many
overruns in a row (END_OVERRUNS) or in a window (END_LATE_FRACTION), a full
ring (END_RING_FULL) or a recording that failed (END_WRITE_ERROR).
END_NETWORK: the rig cannot be reached any more at step ``L_LINK_K`` (no
safe state is possible then; ``L_END_BEFORE`` keeps what was under way).
``stop[0]``: STOP_REQUEST, STOP_EMERGENCY, STOP_WRITE_ERROR or
STOP_STABILITY (the live stability margin fell below
``rig.safety.min_stability_margin``, END_STABILITY) or STOP_SUBSTRUCTURE
(an external substructure, OpenSees, cannot go on: END_SUBSTRUCTURE) ask for the safe state
at the next step; STOP_ABANDON (the owner is gone) ends at once.
``stop[1]``: with ``P_MARGIN_GATE`` (fast mode with the stability
interlock), the loop waits before step ``stop[1]`` until the owner has
checked the margin on the steps before it and moved it on, so a fast run
cannot outrun its interlock; a margin below the limit sets STOP_STABILITY
and leaves the gate where it is, so the safe state begins at that step.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .clock import monotonic, wait_until
from .compensator import coefficients, compensate, in_force
from .estimator import FROZEN, K_FLOOR, TAU_FLOOR, ekf_step
from .rigs.compiled import rig_read, rig_rtt, rig_saturated, rig_truth, rig_write
from .safety import (
    HOLD_STEPS,
    REST,
    TRIP_NONE,
    check_command,
    check_reading,
    emergency_ramp_steps,
    ramp_steps,
    safe_command,
)
from .substructure import ns_step
from .telemetry import COL, N_FIELDS

# The parts of a run, grouped as the paper's step reads (numba named tuples
# of arrays; each part's layout is documented in its module).
Drive = namedtuple("Drive", "xg_dd d")                # ground motion xg_dd (NS runs) or prescribed d (n+1)
Estimator = namedtuple("Estimator", "x P par")        # engine.estimator
Substructure = namedtuple("Substructure", "par state")  # engine.substructure; empty par: none
Compensator = namedtuple("Compensator", "par state")  # engine.compensator
Ring = namedtuple("Ring", "rows events ctrl")         # telemetry rows, events, counters
Loop = namedtuple("Loop", "state par safety stop")    # loop state, loop par, engine.safety par, stop flag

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
_T_WALL = COL["t_wall"]
_TAU_HAT = COL["tau_hat"]
_TAU_TRUE = COL["tau_true"]
_X_TOP = COL["x_top"]
_XG_DD = COL["xg_dd"]
_Y = COL["y"]
_A0 = COL["a0"]
_A1 = COL["a1"]
_A2 = COL["a2"]
_GUARDS = COL["guards"]
_TAU_C = COL["tau_c"]
_K_C = COL["k_c"]
_TARGET = COL["target"]
_ANALYSIS_STEP = COL["analysis_step"]
_ANALYSIS_T = COL["analysis_t"]

# loop.par layout: what the skeleton is told
P_DT = 0               # control period dt, s
P_STEPS = 1            # steps of the test
P_REALTIME = 2         # 1: pace every step at dt
P_PACE_SAFE = 3        # 1: pace the safe state at dt in fast mode too (a rig that may be real)
P_WAIT_FOR_RING = 4    # 1: a full ring waits for the owner (fast mode); 0: it is a safe-state cause
P_MAX_CONSECUTIVE = 5  # watchdog: overruns in a row before the safe state; 0: off
P_WINDOW = 6           # watchdog: steps per window of the overrun fraction
P_MAX_FRACTION = 7     # watchdog: overrun fraction of a window before the safe state; >= 1: off
P_HOLD_ON_SAT = 8      # 1: the EKF holds tau and k while a saturation guard is on
P_SAT_HOLD = 9         # steps a saturation guard stays on after its cause
P_MAX_VELOCITY = 10    # rig.max_velocity, m/s (inf: not checked)
P_MARGIN_GATE = 11     # 1: wait before step stop[1] for the owner's stability check (fast mode)
N_LOOP_PAR = 12

# loop.state layout
L_R_PREV = 0      # r_{k-1}: the command held over the interval that ends at t_k
L_D = 1           # d_k: the desired displacement for the current step
L_GUARDS = 2      # guard bits active after the previous step, to record changes only
L_OVERRUNS = 3    # realtime: steps that ended more than dt after their release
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
L_HOLD_N = 14     # steps of the safe state's hold
L_T0 = 15         # monotonic time of step 0's release: the origin of t_wall, s
L_NEXT = 16       # realtime: release time of the next step, monotonic s
L_RELEASE = 17    # release time of the current step, monotonic s
L_START = 18      # start of the current step, monotonic s
L_LAST_START = 19  # start of the previous step, monotonic s
L_STRETCH = 20    # realtime: how far late steps moved the schedule, in all, s
L_WIN_K0 = 21     # watchdog: first step of the current window
L_WIN_OVER = 22   # watchdog: overruns in the current window
L_LINK_K = 23     # END_NETWORK: the step at which the rig was lost
L_END_BEFORE = 24  # END_NETWORK: the END_* code under way when the rig was lost
L_EMERGENCY = 25  # 1 once an emergency stop's ramp is under way
L_PLAN_K0 = 26    # first step of the hold and ramp under way (an emergency stop re-plans them)
L_SAT_COMMAND = 27   # last step whose sample is held for the command at the stroke
L_SAT_RIG = 28       # ... for the rig's own report of saturation
L_SAT_VELOCITY = 29  # ... for a command beyond rig.max_velocity
N_LOOP_STATE = 30

END_DONE, END_STOP, END_OVERRUNS, END_RING_FULL, END_TRIP, END_NETWORK = 0, 1, 2, 3, 4, 5
END_LATE_FRACTION, END_EMERGENCY, END_WRITE_ERROR, END_STABILITY, END_SUBSTRUCTURE = 6, 7, 8, 9, 10
STOP_REQUEST, STOP_EMERGENCY, STOP_WRITE_ERROR, STOP_STABILITY, STOP_SUBSTRUCTURE, STOP_ABANDON = \
    1, 2, 3, 4, 5, 9   # values of stop[0]

# begin_step's answers
BEGIN_GO, BEGIN_WAIT, BEGIN_END = 0, 1, 2

# ring control (int64): [written, consumed, events_written]
RING_WRITTEN, RING_CONSUMED, RING_EVENTS = 0, 1, 2

# event codes: (step, code, value_a, value_b) rows in the event ring
EV_TAU_FLOOR, EV_TAU_FLOOR_OFF = 1, 2
EV_K_FLOOR, EV_K_FLOOR_OFF = 3, 4
EV_FROZEN, EV_FROZEN_OFF = 5, 6
EV_SATURATED, EV_SATURATED_OFF = 7, 8              # values: r, d; then the hold's end: r, d
EV_OVERRUN_ABORT = 9     # values: overruns in a row, overruns in all
EV_RING_FULL = 10        # values: ring rows
EV_SAFE_STATE = 11       # values: r_hold, rest position
EV_SAFE_DONE = 12        # values: r (the rest position), y
EV_LATE_FRACTION = 13    # values: overrun fraction of the window, its limit
EV_EMERGENCY = 14        # values: r_hold, ramp steps
EV_RIG_SATURATED, EV_RIG_SATURATED_OFF = 15, 16      # values: y, r_{k-1}
EV_VELOCITY, EV_VELOCITY_OFF = 17, 18                # values: the velocity asked for, rig.max_velocity
EV_ACTUATOR = 19         # several actuators: the trip just before was this one's; values: actuator (1, 2, ...), actuators
EV_TRIP = 20             # + engine.safety TRIP_* code; values as TRIP_TEXT
# guard bits beside the estimator's (TAU_FLOOR 1, K_FLOOR 2, FROZEN 4,
# NO_EXCITATION 8, HELD 16): the saturations (module docstring)
GUARD_SATURATED, GUARD_RIG_SATURATED, GUARD_VELOCITY = 32, 64, 128
GUARDS_SATURATION = GUARD_SATURATED | GUARD_RIG_SATURATED | GUARD_VELOCITY


def new_ring(capacity: int, event_capacity: int = 4096, width: int = N_FIELDS) -> Ring:
    """Ring of telemetry rows, the event table, and the control counters.
    An external substructure's columns (target, analysis_step,
    analysis_t) are NaN unless its session writes them (OpenSees).
    ``width``: N_FIELDS, or N_FIELDS_WIDE for two actuators (engine.telemetry)."""
    rows = np.zeros((capacity, width))
    rows[:, _TARGET] = rows[:, _ANALYSIS_STEP] = rows[:, _ANALYSIS_T] = np.nan
    return Ring(rows, np.zeros((event_capacity, 4)), np.zeros(3, dtype=np.int64))


def new_loop(dt: float, n_steps: int, realtime: bool, pace_safe: bool, max_consecutive: int,
             window: int, max_fraction: float, safety_par: np.ndarray, hold_on_saturation: bool = True,
             saturation_hold: float = 0.0, max_velocity: float | None = None, margin_gate: bool = False) -> Loop:
    """The loop's state and parameters at step 0 (layouts above).

    ``saturation_hold`` (s) and ``max_velocity`` (m/s, None: not checked)
    as in the module docstring; ``margin_gate``: the loop waits on the
    owner's stability check (``stop[1]``)."""
    par = np.zeros(N_LOOP_PAR)
    par[P_DT] = dt
    par[P_STEPS] = n_steps
    par[P_REALTIME] = 1.0 if realtime else 0.0
    par[P_PACE_SAFE] = 1.0 if pace_safe else 0.0
    par[P_WAIT_FOR_RING] = 0.0 if realtime else 1.0
    par[P_MAX_CONSECUTIVE] = max_consecutive
    par[P_WINDOW] = max(1, window)
    par[P_MAX_FRACTION] = max_fraction
    par[P_HOLD_ON_SAT] = 1.0 if hold_on_saturation else 0.0
    par[P_SAT_HOLD] = round(saturation_hold / dt)
    par[P_MAX_VELOCITY] = np.inf if max_velocity is None else max_velocity
    par[P_MARGIN_GATE] = 1.0 if margin_gate else 0.0
    state = np.zeros(N_LOOP_STATE)
    state[L_LAST_START] = -np.inf
    state[L_SAT_COMMAND] = state[L_SAT_RIG] = state[L_SAT_VELOCITY] = -1.0
    return Loop(state, par, safety_par, new_stop())


def new_stop() -> np.ndarray:
    """The stop flag ``stop[0]`` and the stability gate ``stop[1]`` (module docstring)."""
    return np.zeros(2, dtype=np.int64)


def start_clock(lp: Loop, t_origin: float) -> None:
    """Release step 0 at ``t_origin`` (monotonic s), the origin of t_wall."""
    lp.state[L_T0] = t_origin
    lp.state[L_NEXT] = t_origin


@njit(cache=True, nogil=True)
def _event(ring, k, code, a, b):
    events, ctrl = ring.events, ring.ctrl
    n = ctrl[RING_EVENTS]
    if n < events.shape[0]:
        events[n, 0] = k
        events[n, 1] = code
        events[n, 2] = a
        events[n, 3] = b
    ctrl[RING_EVENTS] = n + 1


@njit(cache=True, nogil=True)
def _guard_events(ring, k, before, after, bit, on, off, a, b):
    if (after & bit) and not (before & bit):
        _event(ring, k, on, a, b)
    elif (before & bit) and not (after & bit):
        _event(ring, k, off, a, b)


@njit(cache=True, nogil=True)
def _saturations(k, y, rig_sat, est, lp):
    """The saturation guard bits of step k's sample (r_{k-1}, y_k): each on
    from its cause for ``P_SAT_HOLD`` steps more (module docstring).
    Returns (bits, the velocity the command asks for in m/s)."""
    ls, par = lp.state, lp.par
    velocity = 0.0
    if par[P_MAX_VELOCITY] < np.inf:
        velocity = abs(est.x[2] * ls[L_R_PREV] - y) / est.x[1]  # the first-order model's y' (eq. 1)
        if velocity > par[P_MAX_VELOCITY]:
            ls[L_SAT_VELOCITY] = k + par[P_SAT_HOLD]
    if rig_sat:
        ls[L_SAT_RIG] = k + par[P_SAT_HOLD]
    bits = 0
    if k <= ls[L_SAT_COMMAND]:
        bits |= GUARD_SATURATED
    if k <= ls[L_SAT_RIG]:
        bits |= GUARD_RIG_SATURATED
    if k <= ls[L_SAT_VELOCITY]:
        bits |= GUARD_VELOCITY
    return bits, velocity


@njit(cache=True, nogil=True)
def control_step(k, y, F, xg_dd, drive, est, ns, comp, lp, row, ring, rig_sat=False):
    """Estimate, integrate, compensate and publish for step k; returns r_k.

    ``xg_dd`` is this step's ground acceleration; ``drive.d`` the prescribed
    d (length n+1) when there is no substructure (``ns.par`` empty);
    ``rig_sat`` the rig's report that it could not follow the last command."""
    ls = lp.state
    # estimate: eqs. (10)-(18) with (r_{k-1}, y_k), tau and k held on a
    # saturated sample
    sat, velocity = _saturations(k, y, rig_sat, est, lp)
    hold = sat != 0 and lp.par[P_HOLD_ON_SAT] != 0.0
    flags, innovation = ekf_step(est.x, est.P, est.par, ls[L_R_PREV], y, hold)
    tau_hat = est.x[1]
    k_hat = est.x[2]
    # integrate: d_{k+1}
    if ns.par.shape[0] > 0:
        d_next, a_abs, x_top = ns_step(ns.par, ns.state, xg_dd, F)
    else:
        d_next = drive.d[k + 1]
        a_abs = 0.0
        x_top = 0.0
    # compensate: eq. (19) (or a baseline), saturated to the stroke
    r, saturated = compensate(comp.par, comp.state, d_next, y, tau_hat, k_hat, sat != 0)
    if saturated:
        # the next sample, (r_k, y_{k+1}), is the one the stroke spoils
        ls[L_SAT_COMMAND] = k + 1 + lp.par[P_SAT_HOLD]
        sat |= GUARD_SATURATED
    # guard changes become events (the estimator's guards and the saturations)
    guards = flags | sat
    before = int(ls[L_GUARDS])
    if guards != before:
        _guard_events(ring, k, before, guards, TAU_FLOOR, EV_TAU_FLOOR, EV_TAU_FLOOR_OFF, tau_hat, k_hat)
        _guard_events(ring, k, before, guards, K_FLOOR, EV_K_FLOOR, EV_K_FLOOR_OFF, tau_hat, k_hat)
        _guard_events(ring, k, before, guards, FROZEN, EV_FROZEN, EV_FROZEN_OFF, y, innovation)
        _guard_events(ring, k, before, guards, GUARD_SATURATED, EV_SATURATED, EV_SATURATED_OFF, r, d_next)
        _guard_events(ring, k, before, guards, GUARD_RIG_SATURATED, EV_RIG_SATURATED, EV_RIG_SATURATED_OFF,
                      y, ls[L_R_PREV])
        _guard_events(ring, k, before, guards, GUARD_VELOCITY, EV_VELOCITY, EV_VELOCITY_OFF,
                      velocity, lp.par[P_MAX_VELOCITY])
        ls[L_GUARDS] = guards
    # publish
    row[_T] = k * lp.par[P_DT]
    row[_XG_DD] = xg_dd
    row[_D] = ls[L_D]
    row[_R] = r
    row[_Y] = y
    row[_FORCE] = F
    row[_TAU_HAT] = tau_hat
    row[_K_HAT] = k_hat
    row[_P_Y] = est.P[0, 0]
    row[_P_TAU] = est.P[1, 1]
    row[_P_K] = est.P[2, 2]
    row[_INNOVATION] = innovation
    row[_A_ABS] = a_abs
    row[_X_TOP] = x_top
    row[_A0], row[_A1], row[_A2] = coefficients(comp.par, comp.state)
    row[_GUARDS] = guards
    row[_TAU_C], row[_K_C] = in_force(comp.par, comp.state)
    ls[L_R_PREV] = r
    ls[L_D] = d_next
    return r


@njit(cache=True, nogil=True)
def enter_safe_state(k, cause, lp, ring):
    """Put the run into its safe state from step k on, for the END_* ``cause``:
    hold the last command sent, then ramp to rest (an emergency stop: one
    step of hold, the fastest ramp allowed).  Does nothing if the run is in
    its safe state already."""
    ls, sp, dt = lp.state, lp.safety, lp.par[P_DT]
    if ls[L_SAFE] != 0:
        return
    r_hold = ls[L_R_PREV]
    ls[L_SAFE] = 1.0
    ls[L_SAFE_K0] = k
    ls[L_PLAN_K0] = k
    ls[L_HOLD] = r_hold
    if cause == END_EMERGENCY:
        ls[L_EMERGENCY] = 1.0
        ls[L_HOLD_N] = 1.0
        ls[L_RAMP] = emergency_ramp_steps(sp, r_hold, dt)
        _event(ring, k, EV_EMERGENCY, r_hold, ls[L_RAMP])
    else:
        ls[L_HOLD_N] = sp[HOLD_STEPS]
        ls[L_RAMP] = ramp_steps(sp, r_hold, dt)
    ls[L_END] = cause
    _event(ring, k, EV_SAFE_STATE, r_hold, sp[REST])


@njit(cache=True, nogil=True)
def _emergency_during_safe_state(k, lp, ring):
    """An emergency stop while the safe state's hold or ramp is under way:
    ramp from the command now in force at the emergency rate instead.  The
    run keeps the cause it has (a trip stays the reason), but a plain stop
    becomes an emergency stop."""
    ls = lp.state
    r_now = ls[L_R_PREV]
    ls[L_EMERGENCY] = 1.0
    ls[L_PLAN_K0] = k
    ls[L_HOLD] = r_now
    ls[L_HOLD_N] = 1.0
    ls[L_RAMP] = emergency_ramp_steps(lp.safety, r_now, lp.par[P_DT])
    if ls[L_END] == END_STOP:
        ls[L_END] = END_EMERGENCY
    _event(ring, k, EV_EMERGENCY, r_now, ls[L_RAMP])


@njit(cache=True, nogil=True)
def safe_step(k, y, F, est, comp, lp, row, ring):
    """Step k of the safe state: the hold or the ramp command, and the row.

    The estimates (and an ATS compensator's coefficients) stay frozen at
    their last values; d, xg_dd, the innovation
    and the substructure's outputs are NaN (the test is over).  Returns
    (r_k, done), done on the step that commands the rest position."""
    ls = lp.state
    r, done = safe_command(lp.safety, k - ls[L_PLAN_K0], ls[L_HOLD], ls[L_RAMP], ls[L_HOLD_N])
    row[_T] = k * lp.par[P_DT]
    row[_XG_DD] = np.nan
    row[_D] = np.nan
    row[_R] = r
    row[_Y] = y
    row[_FORCE] = F
    row[_TAU_HAT] = est.x[1]
    row[_K_HAT] = est.x[2]
    row[_P_Y] = est.P[0, 0]
    row[_P_TAU] = est.P[1, 1]
    row[_P_K] = est.P[2, 2]
    row[_INNOVATION] = np.nan
    row[_A_ABS] = np.nan
    row[_X_TOP] = np.nan
    row[_A0], row[_A1], row[_A2] = coefficients(comp.par, comp.state)
    row[_GUARDS] = ls[L_GUARDS]
    row[_TAU_C], row[_K_C] = in_force(comp.par, comp.state)
    ls[L_R_PREV] = r
    if done:
        _event(ring, k, EV_SAFE_DONE, r, y)
    return r, done


@njit(cache=True, nogil=True)
def guarded_step(k, y, F, drive, est, ns, comp, lp, row, ring, rig_sat=False):
    """Step k between read and write, interlocks included; returns (r_k, done).

    check the reading -> estimate, integrate, compensate (``control_step``)
    -> check the command.  A trip records an event (EV_TRIP + code), keeps
    the tripped command from being sent and makes this step the first of the
    safe state; in the safe state the step is ``safe_step``.  ``done``: the
    safe state is complete, the run ends after this step."""
    ls = lp.state
    if ls[L_SAFE] == 0:
        r_prev = ls[L_R_PREV]
        code, a, b = check_reading(lp.safety, y, F, r_prev)
        if code == TRIP_NONE:
            xg = drive.xg_dd[k] if drive.xg_dd.shape[0] > 0 else 0.0
            r = control_step(k, y, F, xg, drive, est, ns, comp, lp, row, ring, rig_sat)
            code, a, b = check_command(lp.safety, r, r_prev, lp.par[P_DT])
            if code == TRIP_NONE:
                return r, False
            ls[L_R_PREV] = r_prev  # the tripped command is never sent
        _event(ring, k, EV_TRIP + code, a, b)
        ls[L_TRIP] = code
        ls[L_TRIP_A] = a
        ls[L_TRIP_B] = b
        enter_safe_state(k, END_TRIP, lp, ring)
    return safe_step(k, y, F, est, comp, lp, row, ring)


@njit(cache=True, nogil=True)
def begin_step(k, lp, ring):
    """Before step k: act on a stop request, make sure the ring has room, and
    wait for the step's release.  Returns BEGIN_GO (the step may run; its
    release and start are in ``L_RELEASE`` / ``L_START``), BEGIN_WAIT (the
    ring is full, or the stability gate is closed: call again once the owner
    has drained it) or BEGIN_END."""
    ls, par, stop = lp.state, lp.par, lp.stop
    if stop[0] >= STOP_ABANDON:
        return BEGIN_END
    if ls[L_SAFE] == 0:
        if k >= par[P_STEPS]:
            return BEGIN_END
        if stop[0] == STOP_REQUEST:
            enter_safe_state(k, END_STOP, lp, ring)
        elif stop[0] == STOP_EMERGENCY:
            enter_safe_state(k, END_EMERGENCY, lp, ring)
        elif stop[0] == STOP_WRITE_ERROR:
            enter_safe_state(k, END_WRITE_ERROR, lp, ring)
        elif stop[0] == STOP_STABILITY:
            enter_safe_state(k, END_STABILITY, lp, ring)
        elif stop[0] == STOP_SUBSTRUCTURE:
            enter_safe_state(k, END_SUBSTRUCTURE, lp, ring)
        elif par[P_MARGIN_GATE] != 0.0 and k >= stop[1]:
            return BEGIN_WAIT  # the owner has not checked the margin up to here yet
    elif stop[0] == STOP_EMERGENCY and ls[L_EMERGENCY] == 0:
        _emergency_during_safe_state(k, lp, ring)
    if k - ring.ctrl[RING_CONSUMED] >= ring.rows.shape[0]:
        if par[P_WAIT_FOR_RING] == 0.0 and ls[L_SAFE] == 0:
            # realtime: the test never waits on the disk; the safe state does,
            # since a recording must not lose a step
            _event(ring, k, EV_RING_FULL, ring.rows.shape[0], 0.0)
            enter_safe_state(k, END_RING_FULL, lp, ring)
        return BEGIN_WAIT
    dt = par[P_DT]
    safe = ls[L_SAFE] != 0
    if par[P_REALTIME] != 0.0:
        release = ls[L_NEXT]
        if safe:
            release = max(release, ls[L_LAST_START] + dt)
        start = wait_until(release)
    elif safe and par[P_PACE_SAFE] != 0.0:
        release = ls[L_LAST_START] + dt
        start = wait_until(release)
    else:
        start = monotonic()
        release = start
    ls[L_RELEASE] = release
    ls[L_START] = start
    return BEGIN_GO


@njit(cache=True, nogil=True)
def end_step(k, lp, row, ring, rtt, tau_true, k_true, done):
    """After step k was written to the rig: complete and publish its row,
    then (realtime) count an overrun, run the watchdog and set the next
    release.  Returns True when the run ends after this step."""
    ls, par = lp.state, lp.par
    dt = par[P_DT]
    release, start = ls[L_RELEASE], ls[L_START]
    realtime = par[P_REALTIME] != 0.0
    row[_TAU_TRUE] = tau_true
    row[_K_TRUE] = k_true
    row[_RTT] = rtt
    row[_LATENESS] = start - release if realtime else 0.0
    row[_T_WALL] = start - ls[L_T0]
    ring.ctrl[RING_WRITTEN] = k + 1   # publish: the row is complete
    ls[L_STEPS] = k + 1
    ls[L_LAST_START] = start
    if done:
        return True
    if realtime:
        _count_overrun(k, release, monotonic(), lp, ring)
        # the schedule: a step that started more than dt/2 late re-anchors
        # it, so missed release points are skipped, never replayed
        late = start - release
        if late > 0.5 * dt:
            ls[L_NEXT] = start + dt
            ls[L_STRETCH] += late
        else:
            ls[L_NEXT] = release + dt
    return False


@njit(cache=True, nogil=True)
def _count_overrun(k, release, end, lp, ring):
    """Count an overrun (step k ended more than dt after its release) and
    enter the safe state from the next step when the watchdog's limits are
    passed: overruns in a row, or the overrun fraction of a window."""
    ls, par = lp.state, lp.par
    if end - release > par[P_DT]:
        ls[L_OVERRUNS] += 1
        ls[L_CONSEC] += 1
        ls[L_WIN_OVER] += 1
    else:
        ls[L_CONSEC] = 0
    if ls[L_SAFE] != 0:
        return
    limit = par[P_MAX_CONSECUTIVE]
    if limit > 0 and ls[L_CONSEC] >= limit:
        _event(ring, k, EV_OVERRUN_ABORT, ls[L_CONSEC], ls[L_OVERRUNS])
        enter_safe_state(k + 1, END_OVERRUNS, lp, ring)
        return
    window = par[P_WINDOW]
    if k + 1 - ls[L_WIN_K0] >= window:
        fraction = ls[L_WIN_OVER] / window
        ls[L_WIN_K0] = k + 1
        ls[L_WIN_OVER] = 0
        if fraction > par[P_MAX_FRACTION]:
            _event(ring, k, EV_LATE_FRACTION, fraction, par[P_MAX_FRACTION])
            enter_safe_state(k + 1, END_LATE_FRACTION, lp, ring)


@njit(cache=True, nogil=True)
def _link_lost(k, lp):
    """The rig cannot be reached at step k: the run ends here (END_NETWORK)."""
    ls = lp.state
    ls[L_LINK_K] = k
    ls[L_END_BEFORE] = ls[L_END]
    ls[L_END] = END_NETWORK


@njit(cache=True, nogil=True)
def run_steps(k0, drive, est, ns, comp, rig, lp, ring):
    """Steps from k0 on a rig the compiled code can drive (simulated or
    network), then the safe state if one began, entirely in compiled code:
    ``begin_step`` -> read -> ``guarded_step`` -> write -> ``end_step``.

    Row k goes to ``ring.rows[k % len(ring.rows)]``.  A rig lost mid-step
    ends the run at once (END_NETWORK); that step is not published.
    Returns the number of steps completed."""
    lp.state[L_END] = END_DONE
    cap = ring.rows.shape[0]
    k = k0
    while True:
        code = begin_step(k, lp, ring)
        if code == BEGIN_END:
            return k
        if code == BEGIN_WAIT:
            monotonic()  # an opaque call, so the ring's counters are read afresh
            continue
        row = ring.rows[k % cap]
        ok, y, F = rig_read(rig)
        if not ok:
            _link_lost(k, lp)
            return k
        tau_true, k_true = rig_truth(rig)
        r, done = guarded_step(k, y, F, drive, est, ns, comp, lp, row, ring, rig_saturated(rig))
        if not rig_write(rig, r):
            _link_lost(k, lp)
            return k
        if end_step(k, lp, row, ring, rig_rtt(rig), tau_true, k_true, done):
            return k + 1
        k += 1


# step_to's answers
STEP_PENDING, STEP_ENDED, STEP_LINK_LOST = 0, 1, 2
# the reading of a begun step, as step_to keeps it: y, F, tau_true, k_true, rig saturated
N_PENDING = 5


@njit(cache=True, nogil=True)
def begin_and_read(k, pending, rig, lp, ring):
    """``begin_step`` (waiting while the ring is full or the gate shut), then
    the rig's reading of step k into ``pending``.  Returns STEP_PENDING,
    STEP_ENDED (begin_step ended the run) or STEP_LINK_LOST."""
    while True:
        code = begin_step(k, lp, ring)
        if code == BEGIN_END:
            return STEP_ENDED
        if code == BEGIN_GO:
            break
        monotonic()  # an opaque call, so the ring's counters are read afresh
    ok, y, F = rig_read(rig)
    if not ok:
        _link_lost(k, lp)
        return STEP_LINK_LOST
    tau_true, k_true = rig_truth(rig)
    pending[0] = y
    pending[1] = F
    pending[2] = tau_true
    pending[3] = k_true
    pending[4] = 1.0 if rig_saturated(rig) else 0.0
    return STEP_PENDING


@njit(cache=True, nogil=True)
def begin_first(pending, rig, lp, ring):
    """Begin step 0 and read the rig: the reading an external substructure
    (OpenSees) is answered with before its first target.  ``lp.state[L_END]``
    starts as END_DONE, as in ``run_steps``."""
    lp.state[L_END] = END_DONE
    return begin_and_read(0, pending, rig, lp, ring)


@njit(cache=True, nogil=True)
def complete_step(k, pending, drive, est, ns, comp, rig, lp, ring, tag):
    """Complete step k, begun with its reading in ``pending``: ``guarded_step``
    with d_{k+1} = drive.d[k+1], write, ``end_step``.  ``tag``: the external
    substructure's columns of the row (target, analysis_step, analysis_t;
    the target and its time NaN in the safe state, as d).  Returns
    STEP_PENDING (step k + 1 may begin), STEP_ENDED (the run ended after
    step k) or STEP_LINK_LOST."""
    row = ring.rows[k % ring.rows.shape[0]]
    r, done = guarded_step(k, pending[0], pending[1], drive, est, ns, comp, lp, row, ring, pending[4] != 0.0)
    if not rig_write(rig, r):
        _link_lost(k, lp)
        return STEP_LINK_LOST
    safe = lp.state[L_SAFE] != 0
    row[_TARGET] = np.nan if safe else tag[0]
    row[_ANALYSIS_STEP] = tag[1]
    row[_ANALYSIS_T] = np.nan if safe else tag[2]
    if end_step(k, lp, row, ring, rig_rtt(rig), pending[2], pending[3], done):
        return STEP_ENDED
    return STEP_PENDING


@njit(cache=True, nogil=True)
def step_to(k, k_end, pending, drive, est, ns, comp, rig, lp, ring, tag):
    """The steps of ``run_steps`` split at the reading, for a substructure
    outside the loop (OpenSees): step k has begun and its reading is in
    ``pending``; complete it (``complete_step``, its row tagged with
    ``tag``), run the full steps up to k_end, then begin step k_end and
    read it, so that its force answers the substructure before the next
    target is known.  A safe state that begins on the way runs to its end
    here.

    Returns (k, answer): the begun step and STEP_PENDING, or the steps
    completed and STEP_ENDED / STEP_LINK_LOST."""
    while True:
        answer = complete_step(k, pending, drive, est, ns, comp, rig, lp, ring, tag)
        if answer == STEP_LINK_LOST:
            return k, answer
        if answer == STEP_ENDED:
            return k + 1, answer
        k += 1
        answer = begin_and_read(k, pending, rig, lp, ring)
        if answer != STEP_PENDING:
            return k, answer
        if k >= k_end and lp.state[L_SAFE] == 0:
            return k, STEP_PENDING
