"""A run: one configured test on one rig, from ``created`` to a final state.

The ``Run`` owns configuration, events and I/O; the step itself is compiled
(``engine.loop``).  It builds every part before anything moves (a bad file or
value fails here, leaving no half-started run and no file), then runs the loop
in a worker thread that holds no GIL, and drains the loop's ring in the
calling thread: rows go to the MCAP recording (every step), to the metrics
columns and to listeners (``subscribe``), which may be slow without slowing
the loop.

Every run ends in a defined way.  A stop request, an interlock trip
(``engine.safety``), too many realtime overruns in a row or a recorder that
fell behind put the command into the safe state -- hold the last command,
ramp to the rest position, recorded like any step -- and the run ends
``stopped`` (a stop request) or ``aborted`` with the reason.  A rig that
cannot be reached any more (``RigLinkError``: a timed-out step, a lost
connection) cannot be commanded to a safe state: the run ends ``aborted``
at once.  In every case the recording is finished and readable.

Beside the ``state`` (the six values above, which every client compares
with) a run has a ``verdict``: what the rig is doing or did, as a station
manager shows it -- ``running``, ``safe-state`` (the hold or ramp under way,
``reason`` saying why), ``completed``, ``completed-not-realtime`` (a
realtime run with more than ``NOT_REALTIME_LATE_PCT`` % of its steps late,
or stretched by more than ``NOT_REALTIME_STRETCH_PCT`` % of its length),
``stopped``, ``emergency-stopped``, ``aborted`` or ``failed`` -- and a
``cause``, a short tag of which rule decided it (``interlock:max_error``,
``watchdog:max_consecutive_overruns``, ``late-steps``, ...).  Both are
decided here once; the recording keeps them in its metrics.

The package, one job per module: ``life`` (the ``Run``: its thread, Ctrl-C,
stop and emergency stop, its state), ``build`` (the parts from the
config), ``steps`` (the loop's thread), ``drain`` (the ring into the
recording, which it owns, the kept columns and the listeners), ``health``
(realtime health), ``gate`` (the live stability margin and its interlock),
``outcome`` (state, end reason, verdict, metrics) and ``plan`` (the
interlock limits, the watchdog and the stop plan a run holds to).
"""
from .health import HEALTH_PERIOD
from .life import Run, new_run_id
from .outcome import FINAL_STATES, NOT_REALTIME_LATE_PCT, NOT_REALTIME_STRETCH_PCT, STATES, VERDICTS, is_final
from .plan import config_plan, safety_limits, stop_plan, stop_wait_s, watchdog_limits

__all__ = ["FINAL_STATES", "HEALTH_PERIOD", "NOT_REALTIME_LATE_PCT", "NOT_REALTIME_STRETCH_PCT", "STATES", "VERDICTS",
           "Run", "config_plan", "is_final", "new_run_id", "safety_limits", "stop_plan", "stop_wait_s",
           "watchdog_limits"]
