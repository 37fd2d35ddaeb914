"""What a run's events say: kind, severity and a sentence for each event code
the loop records (``engine.loop`` EV_*), and the severities shared by the
estimator's guards, the interlocks and the real-time watchdog.

Severity, as a lab console shows it:

* ``info`` -- the run goes on as planned (a guard released, the safe state
  complete, a stop asked for);
* ``warning`` -- the run goes on, but something needs the operator's eye (an
  estimate held at its floor, the command saturated at the stroke, the safe
  state begun);
* ``alarm`` -- the test is ending or ended for a fault (an interlock trip, the
  watchdog, the recorder, a lost rig, an emergency stop).
"""
from __future__ import annotations

from . import loop, safety
from .jsonable import jsonable

SEVERITIES = ("info", "warning", "alarm")

# code: (kind, severity, message with {a} and {b}, names of a and b)
_TEXT = {
    loop.EV_TAU_FLOOR: ("estimator-guard", "warning", "tau_hat reached the floor and is held there",
                        ("tau_hat", "k_hat")),
    loop.EV_TAU_FLOOR_OFF: ("estimator-guard", "info", "tau_hat left the floor", ("tau_hat", "k_hat")),
    loop.EV_K_FLOOR: ("estimator-guard", "warning", "k_hat reached the floor and is held there", ("tau_hat", "k_hat")),
    loop.EV_K_FLOOR_OFF: ("estimator-guard", "info", "k_hat left the floor", ("tau_hat", "k_hat")),
    loop.EV_FROZEN: ("estimator-guard", "warning", "non-finite EKF result: estimates frozen at the last good ones",
                     ("y", "innovation")),
    loop.EV_FROZEN_OFF: ("estimator-guard", "info", "EKF finite again: estimates released", ("y", "innovation")),
    loop.EV_SATURATED: ("saturation", "warning", "command r = {a:.4g} m saturated at the rig's stroke (d = {b:.4g} "
                        "m){held}", ("r", "d")),
    loop.EV_SATURATED_OFF: ("saturation", "info", "command r back within the stroke{released}", ("r", "d")),
    loop.EV_RIG_SATURATED: ("saturation", "warning", "the rig reports valve saturation at y = {a:.4g} m: it cannot "
                            "follow the command r = {b:.4g} m{held}", ("y", "r")),
    loop.EV_RIG_SATURATED_OFF: ("saturation", "info", "the rig's valve saturation ended{released}", ("y", "r")),
    loop.EV_VELOCITY: ("saturation", "warning", "velocity saturation: the command asks for {a:.3g} m/s, above "
                       "rig.max_velocity = {b:.3g} m/s; the rig cannot follow{held}", ("velocity", "max_velocity")),
    loop.EV_VELOCITY_OFF: ("saturation", "info", "velocity saturation ended{released}", ("velocity", "max_velocity")),
    loop.EV_OVERRUN_ABORT: ("overrun", "alarm", "{a:.0f} realtime overruns in a row: the watchdog ends the run",
                            ("consecutive", "overruns")),
    loop.EV_LATE_FRACTION: ("overrun", "alarm", "{a:.1%} of the steps of the last overrun window were late (limit "
                            "{b:.1%}): the watchdog ends the run", ("fraction", "max_overrun_fraction")),
    loop.EV_EMERGENCY: ("emergency-stop", "alarm", "emergency stop: ramping from r = {a:.6g} m to rest over "
                        "{b:.0f} steps", ("r_hold", "ramp_steps")),
    loop.EV_RING_FULL: ("recorder", "alarm", "the recorder fell behind the realtime loop: run aborted to lose no step",
                        ("ring_rows", "unused")),
    loop.EV_SAFE_STATE: ("safe-state", "warning", "safe state: holding the command at r = {a:.6g} m, then ramping "
                         "to the rest position {b:.6g} m", ("r_hold", "rest_position")),
    loop.EV_SAFE_DONE: ("safe-state", "info", "safe state complete: command at the rest position {a:.6g} m",
                        ("r", "y")),
    loop.EV_ACTUATOR: ("interlock", "alarm", "the interlock tripped on actuator {a:.0f} of {b:.0f}: every actuator "
                       "goes to its safe state", ("actuator", "actuators")),
}

# events the run itself adds (not from the loop's table), by kind
SEVERITY = {"network": "alarm", "abort": "alarm", "stop": "info", "recorder": "alarm", "stability": "warning",
            "acknowledge": "info"}


def describe(code: int, a: float, b: float, holds: bool = True, where: str = "rig.safety") -> dict:
    """kind, severity, message and values of a loop event (code with its two
    values); ``holds``: the estimator holds tau_hat and k_hat through a
    saturation (``estimator.hold_on_saturation``), which its message says;
    ``where``: the section of a trip's limit (``safety.describe_trip``)."""
    if code > loop.EV_TRIP:
        message, values = safety.describe_trip(code - loop.EV_TRIP, a, b, where)
        return {"kind": "interlock", "severity": "alarm", "message": message, "values": jsonable(values)}
    kind, severity, text, names = _TEXT.get(code, ("event", "warning", f"event code {code}", ("a", "b")))
    message = text.format(a=a, b=b, held=": the estimator holds tau_hat and k_hat" if holds else "",
                          released=": the estimator learns again" if holds else "")
    return {"kind": kind, "severity": severity, "message": message,
            "values": jsonable({names[0]: a, names[1]: b})}
