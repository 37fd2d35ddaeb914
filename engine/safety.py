"""Safety interlocks of a rig and the safe state a run ends in.

Each control step is checked twice, around the paper's estimate -> integrate
-> compensate (``engine.loop``)::

    read     y_k, F_k
    check    check_reading: finite, |y_k| <= max_y, |F_k| <= max_F,
             |r_{k-1} - y_k| <= max_error (the rig's tracking error)
    ...      estimate, integrate, compensate                  -> r_k
    check    check_command: finite, |r_k| <= max_r,
             |r_k - r_{k-1}| / dt <= max_rate
    write    r_k

A bad reading is never fed to the estimator, and a bad command is never
sent.  A trip -- or a stop request, too many realtime overruns, a recorder
that fell behind -- puts the command into the safe state instead:

    hold     r = r_hold, the last command sent, for ``HOLD_STEPS`` steps (>= 1)
    ramp     r linear from r_hold to the rest position over ``ramp_steps``
             steps, the last of which commands the rest position exactly

The ramp is stretched when it would be faster than ``max_rate``.  An
emergency stop holds for one step only and ramps at ``max_rate``, or over
``emergency_ramp_time`` where no rate limit is set (``emergency_ramp_steps``):
the shortest way to rest that is still never a jump.  The
kernels are pure functions of numbers and the ``par`` array; ``make_par``
turns the ``rig.safety`` configuration into that array, filling in the
derived defaults (``limits``).

``par`` layout (float64, length ``PAR_SIZE``):

====  ===============  ====================================================
 0    ``MAX_R``        limit on |r|, m
 1    ``MAX_Y``        limit on |y|, m
 2    ``MAX_F``        limit on |F|, N
 3    ``MAX_ERROR``    limit on |r_{k-1} - y_k|, m
 4    ``MAX_RATE``     limit on |r_k - r_{k-1}| / dt, m/s (inf: none)
 5    ``HOLD_STEPS``   steps of the hold, >= 1
 6    ``RAMP_STEPS``   steps of the ramp at least, >= 1
 7    ``REST``         rest position, m
 8    ``EMERGENCY_RAMP_STEPS``  emergency stop without a rate limit: ramp steps, >= 1
====  ===============  ====================================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .config import RigConfig

MAX_R, MAX_Y, MAX_F, MAX_ERROR, MAX_RATE, HOLD_STEPS, RAMP_STEPS, REST, EMERGENCY_RAMP_STEPS = range(9)
PAR_SIZE = 9

# trip codes, returned with the offending value and the limit (or a second value)
TRIP_NONE = 0
TRIP_NONFINITE_READING = 1   # values: y, F
TRIP_Y = 2                   # values: y, max_y
TRIP_F = 3                   # values: F, max_F
TRIP_ERROR = 4               # values: r_{k-1} - y_k, max_error
TRIP_NONFINITE_COMMAND = 5   # values: r, r_{k-1}
TRIP_R = 6                   # values: r, max_r
TRIP_RATE = 7                # values: rate, max_rate
N_TRIPS = 8

# what each trip says, with the two values as {a} and {b}
TRIP_TEXT = {
    TRIP_NONFINITE_READING: ("non-finite reading from the rig: y = {a:.6g} m, F = {b:.6g} N", ("y", "F")),
    TRIP_Y: ("|y| = {abs_a:.6g} m exceeds {where}.max_y = {b:.6g} m", ("y", "max_y")),
    TRIP_F: ("|F| = {abs_a:.6g} N exceeds {where}.max_F = {b:.6g} N", ("F", "max_F")),
    TRIP_ERROR: ("tracking error |r - y| = {abs_a:.6g} m exceeds {where}.max_error = {b:.6g} m",
                 ("error", "max_error")),
    TRIP_NONFINITE_COMMAND: ("non-finite command r = {a:.6g} m (last command sent {b:.6g} m)", ("r", "r_prev")),
    TRIP_R: ("|r| = {abs_a:.6g} m exceeds {where}.max_r = {b:.6g} m", ("r", "max_r")),
    TRIP_RATE: ("command rate |dr/dt| = {abs_a:.6g} m/s exceeds {where}.max_rate = {b:.6g} m/s",
                ("rate", "max_rate")),
}

# the rig.safety key a trip's limit is (the non-finite trips have none)
TRIP_LIMIT = {TRIP_Y: "max_y", TRIP_F: "max_F", TRIP_ERROR: "max_error", TRIP_R: "max_r", TRIP_RATE: "max_rate"}


def trip_section(code: int, own: set, i: int) -> str:
    """The section whose limit trip ``code`` of actuator ``i`` passed: its
    own (``rig.actuators[i].safety``, the keys in ``own``) or rig.safety."""
    return f"rig.actuators[{i}].safety" if TRIP_LIMIT.get(code) in own else "rig.safety"

ERROR_STROKES = 0.25  # default max_error, in strokes


def limits(cfg: RigConfig, dt: float) -> dict:
    """The interlock limits and safe-state times in force, derived defaults filled in.

    Parameters
    ----------
    cfg : RigConfig
        The ``rig`` section; uses ``stroke`` (m) and ``safety``.
    dt : float
        Control period, s.

    Returns
    -------
    dict
        ``max_r``, ``max_y``, ``max_error`` (m), ``max_F`` (N), ``max_rate``
        (m/s, None: no limit), ``hold_time``, ``ramp_time`` (s),
        ``rest_position`` (m).
    """
    s = cfg.safety
    return {
        "max_r": s.max_r if s.max_r is not None else cfg.stroke,
        "max_y": s.max_y if s.max_y is not None else cfg.stroke,
        "max_F": s.max_F,
        "max_error": s.max_error if s.max_error is not None else ERROR_STROKES * cfg.stroke,
        "max_rate": s.max_rate,  # none: no limit
        "hold_time": s.hold_time, "ramp_time": s.ramp_time, "rest_position": s.rest_position,
        "emergency_ramp_time": s.emergency_ramp_time,
    }


def make_par(cfg: RigConfig, dt: float) -> np.ndarray:
    """The ``par`` array of the kernels (module docstring) for a rig and dt."""
    lim = limits(cfg, dt)
    par = np.empty(PAR_SIZE)
    par[MAX_R] = lim["max_r"]
    par[MAX_Y] = lim["max_y"]
    par[MAX_F] = lim["max_F"]
    par[MAX_ERROR] = lim["max_error"]
    par[MAX_RATE] = math.inf if lim["max_rate"] is None else lim["max_rate"]
    # several actuators share one safe state: its ramp keeps to the lowest of their rates
    for a in getattr(cfg, "actuators", ()):
        if a.safety.max_rate is not None:
            par[MAX_RATE] = min(par[MAX_RATE], a.safety.max_rate)
    par[HOLD_STEPS] = max(1, round(lim["hold_time"] / dt))
    par[RAMP_STEPS] = max(1, round(lim["ramp_time"] / dt))
    par[REST] = lim["rest_position"]
    par[EMERGENCY_RAMP_STEPS] = max(1, round(lim["emergency_ramp_time"] / dt))
    return par


def describe_trip(code: int, a: float, b: float, where: str = "rig.safety") -> tuple[str, dict]:
    """A sentence for a trip and its values by name, for events and the run's
    reason; ``where``: the section whose limit it was (an actuator's own:
    ``rig.actuators[i].safety``)."""
    text, names = TRIP_TEXT.get(code, ("interlock trip code {a}", ("a", "b")))
    return text.format(a=a, b=b, abs_a=abs(a), where=where), {names[0]: a, names[1]: b}


@njit(cache=True, nogil=True)
def check_reading(par, y, F, r_prev):
    """Check the measurement of a step before the estimator sees it.

    Parameters
    ----------
    par : numpy.ndarray
        Safety parameters (module docstring).
    y, F : float
        Measured displacement (m) and force (N) at t_k.
    r_prev : float
        The command held over the interval that ends at t_k, m.

    Returns
    -------
    code : int
        ``TRIP_NONE`` or the first trip found.
    a, b : float
        The trip's values (``TRIP_TEXT``).
    """
    if not (math.isfinite(y) and math.isfinite(F)):
        return TRIP_NONFINITE_READING, y, F
    if abs(y) > par[MAX_Y]:
        return TRIP_Y, y, par[MAX_Y]
    if abs(F) > par[MAX_F]:
        return TRIP_F, F, par[MAX_F]
    error = r_prev - y
    if abs(error) > par[MAX_ERROR]:
        return TRIP_ERROR, error, par[MAX_ERROR]
    return TRIP_NONE, 0.0, 0.0


@njit(cache=True, nogil=True)
def check_command(par, r, r_prev, dt):
    """Check a new command before it is sent.

    Parameters
    ----------
    par : numpy.ndarray
        Safety parameters (module docstring).
    r : float
        The command of this step, m.
    r_prev : float
        The last command sent, m.
    dt : float
        Control period, s.

    Returns
    -------
    code, a, b
        As ``check_reading``.
    """
    if not math.isfinite(r):
        return TRIP_NONFINITE_COMMAND, r, r_prev
    if abs(r) > par[MAX_R]:
        return TRIP_R, r, par[MAX_R]
    rate = (r - r_prev) / dt
    if abs(rate) > par[MAX_RATE]:
        return TRIP_RATE, rate, par[MAX_RATE]
    return TRIP_NONE, 0.0, 0.0


@njit(cache=True, nogil=True)
def ramp_steps(par, r_hold, dt):
    """Steps of the ramp from r_hold (m) to the rest position: ``RAMP_STEPS``,
    or more where that would be faster than ``MAX_RATE``."""
    need = math.ceil(abs(par[REST] - r_hold) / (par[MAX_RATE] * dt) - 1e-9)
    return max(par[RAMP_STEPS], float(need), 1.0)


@njit(cache=True, nogil=True)
def emergency_ramp_steps(par, r_hold, dt):
    """Steps of an emergency stop's ramp from r_hold (m) to rest: at
    ``MAX_RATE``, or ``EMERGENCY_RAMP_STEPS`` where there is no rate limit."""
    if math.isinf(par[MAX_RATE]):
        return par[EMERGENCY_RAMP_STEPS]
    need = math.ceil(abs(par[REST] - r_hold) / (par[MAX_RATE] * dt) - 1e-9)
    return max(float(need), 1.0)


@njit(cache=True, nogil=True)
def safe_command(par, i, r_hold, n_ramp, n_hold):
    """The command of step i of the safe state (i = 0 at its first step).

    Parameters
    ----------
    par : numpy.ndarray
        Safety parameters (module docstring).
    i : int
        Steps since the safe state began.
    r_hold : float
        The command held, m (the last one sent before the safe state).
    n_ramp : float
        Steps of the ramp (``ramp_steps`` or ``emergency_ramp_steps``).
    n_hold : float
        Steps of the hold, >= 1 (``HOLD_STEPS``; 1 for an emergency stop).

    Returns
    -------
    r : float
        The command, m.
    last : bool
        This step commands the rest position: the safe state is complete.
    """
    if i < n_hold:
        return r_hold, False
    j = i - n_hold + 1.0
    if j >= n_ramp:
        return par[REST], True
    return r_hold + (par[REST] - r_hold) * (j / n_ramp), False
