"""How a run ended: its state, reason, verdict and cause, and its metrics.

Every rule that reads the loop's end (``engine.loop``'s ``L_END`` and the
codes beside it) into words is here, once: ``end_state`` (the state and
reason), ``end_reason`` (why the safe state began), ``cause_of`` (the
short tag of the rule), ``verdict`` (what a station manager shows).  The
realtime and network figures of a window of steps are computed by
``percentiles`` and nowhere else: the live health (``engine.run.health``,
the last second) and the run's metrics (the whole run) are the same
function over different windows, and the end of a run no longer than that
second computes them once for both.
"""
from __future__ import annotations

import numpy as np

from .. import loop, metrics, safety

STATES = ("created", "running", "completed", "stopped", "aborted", "failed")
FINAL_STATES = STATES[2:]
# what the rig does or did (engine.run's docstring); a refinement of STATES
VERDICTS = ("created", "running", "safe-state", "completed", "completed-not-realtime", "stopped",
            "emergency-stopped", "aborted", "failed")
# a realtime run that completed is not real time past either of these (RTHS
# needs every step on its deadline: a late step is a delay the compensator
# did not model, a stretched test a slower loading than the record's)
NOT_REALTIME_LATE_PCT = 1.0      # % of the steps late
NOT_REALTIME_STRETCH_PCT = 1.0   # % of the test's length added by late steps
# the interlock a trip code names (engine.safety TRIP_*), for a run's cause
_TRIP_LIMITS = {safety.TRIP_NONFINITE_READING: "nonfinite-reading",
                safety.TRIP_NONFINITE_COMMAND: "nonfinite-command", **safety.TRIP_LIMIT}
# what a saturation guard bit is called in a run's reason
_SATURATION_NAMES = ((loop.GUARD_RIG_SATURATED, "the rig reported valve saturation"),
                     (loop.GUARD_VELOCITY, "the command asked for more than rig.max_velocity"),
                     (loop.GUARD_SATURATED, "the command was at the stroke"))
_CAUSES = {loop.END_STOP: "stop", loop.END_EMERGENCY: "emergency-stop",
           loop.END_OVERRUNS: "watchdog:max_consecutive_overruns",
           loop.END_LATE_FRACTION: "watchdog:max_overrun_fraction", loop.END_RING_FULL: "recorder",
           loop.END_WRITE_ERROR: "recording-write", loop.END_STABILITY: "interlock:min_stability_margin",
           loop.END_NETWORK: "network", loop.END_SUBSTRUCTURE: "substructure:opensees"}


def is_final(state: str) -> bool:
    """Whether a run in ``state`` has ended (its recording finished)."""
    return state in FINAL_STATES


def write_failed(exc: OSError) -> str:
    """The reason of a run whose recording could not be written."""
    return f"the recording could not be written: {exc}"


def cause_of(ls, end: int) -> str | None:
    """The short tag of the rule that began the safe state (END_* ``end``)."""
    if end == loop.END_TRIP:
        return f"interlock:{_TRIP_LIMITS.get(int(ls[loop.L_TRIP]), 'trip')}"
    return _CAUSES.get(end)


def end_reason(ls, end: int, cfg, stop_reason: str | None, write_error: OSError | None,
               stability_reason: str | None, trip_where: str = "rig.safety") -> str | None:
    """Why the safe state began (the reason of a stopped or aborted run):
    ``end`` the END_* code, ``ls`` the loop's state, and what the run was
    told from outside the loop (a stop's reason, the write error, the
    stability interlock's sentence)."""
    if end == loop.END_STOP:
        return stop_reason or "stop requested"
    if end == loop.END_EMERGENCY:
        return stop_reason or "emergency stop"
    if end == loop.END_TRIP:
        text, _ = safety.describe_trip(int(ls[loop.L_TRIP]), float(ls[loop.L_TRIP_A]), float(ls[loop.L_TRIP_B]),
                                       trip_where)
        saturations = [name for bit, name in _SATURATION_NAMES if int(ls[loop.L_GUARDS]) & bit]
        if saturations:
            # the rig could not follow the commanded motion: say so, it is the cause
            text += f" while the rig was saturated ({'; '.join(saturations)})"
        return f"interlock: {text}"
    if end == loop.END_OVERRUNS:
        return f"{cfg.watchdog_consecutive} consecutive realtime overruns (max_consecutive_overruns)"
    if end == loop.END_LATE_FRACTION:
        return (f"more than {cfg.max_overrun_fraction:.0%} of the steps of an overrun window of "
                f"{cfg.watchdog_window} steps were late (max_overrun_fraction)")
    if end == loop.END_RING_FULL:
        return "the recorder fell behind the realtime loop"
    if end == loop.END_WRITE_ERROR:
        return write_failed(write_error)
    if end == loop.END_STABILITY:
        return stability_reason
    if end == loop.END_SUBSTRUCTURE:
        return stop_reason
    return None


def end_state(ls, why: str | None, n_test: int, worker_error: BaseException | None,
              write_error: OSError | None, link_error) -> tuple[str, str | None]:
    """The final state and its reason, from the loop's end (``ls``), why
    its safe state began (``why``, ``end_reason``), the step it began at
    (``n_test``), and the errors of the loop's thread, the recording and
    the rig's link."""
    end = int(ls[loop.L_END])
    if worker_error is not None:
        return "failed", f"{type(worker_error).__name__}: {worker_error}"
    if write_error is not None:
        return "failed", write_failed(write_error)
    if end == loop.END_NETWORK:
        reason = f"network rig: {link_error}"
        if ls[loop.L_SAFE] != 0 and why:
            reason += f" (during the safe state, entered at step {n_test} for: {why})"
        return "aborted", reason
    if end in (loop.END_STOP, loop.END_EMERGENCY):
        return "stopped", why
    if end == loop.END_DONE:
        return "completed", None
    return "aborted", why


def percentiles(kept: dict, window: slice, realtime: bool, timed: bool) -> dict:
    """The lateness (realtime) and round-trip (``timed``: a rig that may be
    real) percentiles over the steps ``window`` of the kept columns, us."""
    out = {}
    if realtime:
        p50, p99 = np.percentile(kept["lateness"][window], (50, 99)) * 1e6
        out["lateness_p50_us"], out["lateness_p99_us"] = float(p50), float(p99)
    if timed:
        p50, p99 = np.percentile(kept["rtt"][window], (50, 99)) * 1e6
        out["rtt_p50_us"], out["rtt_p99_us"] = float(p50), float(p99)
    return out


def timing_metrics(cfg, ls, kept: dict, n: int, timed: bool, whole: dict) -> dict:
    """Realtime and network figures of the whole run of ``n`` steps;
    ``whole``: ``percentiles`` over those steps."""
    out: dict = {}
    if cfg.mode == "realtime" and n > 0:
        out["overruns"] = int(ls[loop.L_OVERRUNS])
        out["overrun_pct"] = 100.0 * ls[loop.L_OVERRUNS] / n
        out["lateness_p50_us"] = whole["lateness_p50_us"]
        out["lateness_p99_us"] = whole["lateness_p99_us"]
        out["lateness_max_us"] = float(np.max(kept["lateness"][:n]) * 1e6)
        # the test stretched where late steps moved the schedule (engine.loop)
        out["stretched_s"] = float(ls[loop.L_STRETCH])
        out["stretched_pct"] = 100.0 * ls[loop.L_STRETCH] / (n * cfg.dt)
        t_wall = kept["t_wall"][:n]
        out["min_step_gap_us"] = float(np.min(np.diff(t_wall)) * 1e6) if n > 1 else None
    if timed and n > 0:
        out["rtt_p50_us"] = whole["rtt_p50_us"]
        out["rtt_p99_us"] = whole["rtt_p99_us"]
        out["rtt_max_us"] = float(np.max(kept["rtt"][:n]) * 1e6)
    return out


def run_metrics(cfg, kept: dict, n: int, n_test: int) -> dict:
    """The test's metrics (``engine.metrics``, over its ``n_test`` steps)
    and the split between the test and its safe state (``n`` steps in all)."""
    out = metrics.compute({name: col[:n_test] for name, col in kept.items()}, cfg.dt, cfg.metrics_start) \
        if n_test > 1 else {"steps": n_test}
    out["steps"] = n
    if n_test < n:
        out["test_steps"] = n_test
        out["safe_state_steps"] = n - n_test
    return out


def late_summary(m: dict) -> str:
    """The reason of a realtime run that completed with late steps."""
    return (f"{m['overrun_pct']:.2g} % of steps late ({m['overruns']} of {m['steps']}; worst "
            f"{m['lateness_max_us'] / 1e3:.3g} ms); the test stretched by {m['stretched_s']:.3g} s")


def verdict(state: str, reason: str | None, ls, end: int, cfg, m: dict,
            write_error: OSError | None) -> tuple[str, str | None, str | None]:
    """The verdict, cause and reason of a run that ended ``state`` (``end``:
    the END_* code that began its safe state; ``m`` its metrics)."""
    if state == "failed":
        return "failed", "recording-write" if write_error is not None else "error", reason
    if state == "stopped":
        emergency = end == loop.END_EMERGENCY or ls[loop.L_EMERGENCY] != 0
        return ("emergency-stopped" if emergency else "stopped"), \
            ("emergency-stop" if emergency else "stop"), reason
    if state == "aborted":
        return "aborted", "network" if int(ls[loop.L_END]) == loop.END_NETWORK else cause_of(ls, end), reason
    if cfg.mode != "realtime" or "overrun_pct" not in m:
        return "completed", None, reason
    late = m["overrun_pct"] > NOT_REALTIME_LATE_PCT
    stretched = m["stretched_pct"] > NOT_REALTIME_STRETCH_PCT
    if not (late or stretched):
        return "completed", None, reason
    which = [f"{m['overrun_pct']:.3g} % of the steps late (limit {NOT_REALTIME_LATE_PCT:g} %)"] if late else []
    if stretched:
        which.append(f"stretched by {m['stretched_s']:.3g} s, {m['stretched_pct']:.3g} % of the test "
                     f"(limit {NOT_REALTIME_STRETCH_PCT:g} %)")
    cause = "+".join(name for name, on in (("late-steps", late), ("stretched", stretched)) if on)
    return "completed-not-realtime", cause, f"not real time ({'; '.join(which)}): {late_summary(m)}"


def live_verdict(ls, cfg, stop_reason, write_error, stability_reason) -> tuple[str, str | None, str | None]:
    """verdict, cause and reason of a running run: ``safe-state`` once its
    loop has entered the safe state, with why (read from the loop's state,
    so it shows before the drain brings the event)."""
    if ls[loop.L_SAFE] == 0:
        return "running", None, None
    end = int(ls[loop.L_END])
    why = end_reason(ls, end, cfg, stop_reason, write_error, stability_reason) or "safe state"
    if ls[loop.L_EMERGENCY] != 0 and end == loop.END_STOP:
        why += "; emergency stop"
    return "safe-state", cause_of(ls, end), why


__all__ = ["FINAL_STATES", "NOT_REALTIME_LATE_PCT", "NOT_REALTIME_STRETCH_PCT", "STATES", "VERDICTS",
           "cause_of", "end_reason", "end_state", "is_final", "late_summary", "live_verdict", "percentiles",
           "run_metrics", "timing_metrics", "verdict"]
