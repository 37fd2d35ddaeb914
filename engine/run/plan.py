"""What a run holds to before it moves: its interlock limits, its watchdog,
and what Stop and Emergency stop would do (``engine.safety``'s hold and
ramp, timed).

These are engine rules: a run computes them once from its own parts
(``Run.limits``, ``Run.stop_plan``); ``config_plan`` answers the same for a
configuration that is not built yet (the server's POST /api/config/plan).
"""
from __future__ import annotations

import math

import numpy as np

from .. import safety
from ..config import RunConfig
from ..rigs import is_simulated, reports_force

# wall time a run may take to end once in its safe state, beyond the safe
# state itself: the metrics and the closing of the file, which a loaded machine slows
END_MARGIN_S = 10.0


def watchdog_limits(cfg: RunConfig) -> dict | None:
    """The realtime watchdog's limits in force for ``cfg`` (None in fast mode)."""
    if cfg.mode != "realtime":
        return None
    return {"max_consecutive_overruns": cfg.watchdog_consecutive,
            "max_overrun_fraction": cfg.max_overrun_fraction,
            "overrun_window_steps": cfg.watchdog_window}


def safety_limits(cfg: RunConfig) -> dict:
    """``engine.safety.limits`` and the stability margin's limit where the
    engine has one (a slot until it does)."""
    out = safety.limits(cfg.rig, cfg.dt)
    out["min_stability_margin"] = getattr(cfg.rig.safety, "min_stability_margin", None)
    return out


def actuator_limits(cfg: RunConfig) -> list[dict] | None:
    """Each actuator's interlock limits as its checks hold to them
    (rig.safety with its own rig.actuators[i].safety), for a rig with
    several; None for one actuator."""
    if cfg.rig.ACTUATORS < 2:
        return None
    return [safety.limits(cfg.rig.actuator_rig(i), cfg.dt) for i in range(cfg.rig.ACTUATORS)]


def paced(mode: str, simulated: bool) -> bool:
    """Whether a run's safe state runs on the wall clock: in a realtime run,
    and on a rig that may be real in every mode (``engine.loop``'s
    ``pace_safe``); else it is computed at once."""
    return mode == "realtime" or not simulated


def stop_plan(par: np.ndarray, dt: float, r_hold: float | None, paced: bool) -> dict:
    """What Stop and Emergency stop would do from the command ``r_hold``
    (m; None: at rest): the exact hold and ramp of ``engine.safety`` for
    its ``par`` array, and whether they run on the wall clock (``paced``)."""
    r = float(r_hold) if r_hold is not None and math.isfinite(r_hold) else par[safety.REST]
    return {
        "paced": paced, "r_hold": r,
        "hold_s": par[safety.HOLD_STEPS] * dt, "ramp_s": float(safety.ramp_steps(par, r, dt)) * dt,
        "emergency_hold_s": dt, "emergency_ramp_s": float(safety.emergency_ramp_steps(par, r, dt)) * dt,
        "rate_limited": math.isfinite(par[safety.MAX_RATE]),
    }


def stop_wait_s(plan: dict, emergency: bool = False) -> float:
    """Wall time a stopped run may take to end: its safe state (``plan``,
    a ``stop_plan``) where it runs on the wall clock, plus ``END_MARGIN_S``."""
    kind = "emergency_" if emergency else ""
    return (plan[f"{kind}hold_s"] + plan[f"{kind}ramp_s"] if plan["paced"] else 0.0) + END_MARGIN_S


def config_plan(cfg: RunConfig) -> dict:
    """What a run of ``cfg`` would hold to before it starts: the mode, the
    rig kind, the interlock limits, the stop plan from rest, the watchdog,
    and whether the rig reports a specimen force; with several actuators
    also ``actuators`` and ``actuator_safety`` (each one's limits, as the
    run's status has them), which a one-actuator plan does not have."""
    par = safety.make_par(cfg.rig, cfg.dt)
    out = {"mode": cfg.mode, "rig": cfg.rig.kind, "safety": safety_limits(cfg),
           "stop_plan": stop_plan(par, cfg.dt, None, paced(cfg.mode, is_simulated(cfg.rig))),
           "watchdog": watchdog_limits(cfg), "has_force": reports_force(cfg.rig.model_dump(mode="json"))}
    own = actuator_limits(cfg)
    if own is not None:
        out["actuators"], out["actuator_safety"] = cfg.rig.ACTUATORS, own
    return out
