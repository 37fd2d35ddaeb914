"""The run's life: one configured test on one rig, from ``created`` to a
final state -- the worker thread, Ctrl-C, stop and emergency stop, the state.

``execute()`` builds the parts (``engine.run.build``), runs the loop in a
worker thread that holds no GIL (``engine.run.steps``) and drains its ring in
the calling thread (``engine.run.drain``); at the end it decides the outcome
(``engine.run.outcome``), finishes the recording, tells whoever asked
(``on_end``) and only then shows the final state.
"""
from __future__ import annotations

import math
import os
import secrets
import signal
import threading
import time
from collections import deque
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__, loop, opensees_run, safety
from ..config import AtsCompensator, RunConfig
from ..jsonable import jsonable
from ..rigs import is_simulated
from ..telemetry import N_FIELDS, N_FIELDS_WIDE
from . import outcome, plan
from .build import Parts, build, rig_simulated
from .drain import Drain, Recorder, empty_columns
from .gate import StabilityGate
from .health import Health
from .steps import python_loop, warm


def new_run_id(preset: str | None) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-{preset or 'custom'}-{secrets.token_hex(4)}"  # runs back to back must not meet


class Run:
    """One test.  ``execute()`` blocks until the run ends; ``stop()`` may be
    called from any thread at any step.

    Before it is built, a run answers from its configuration what it will
    hold to (``limits``, ``stop_plan``, ``simulated``); once built, from the
    parts it built."""

    def __init__(self, config: RunConfig, out_dir: str | Path | None = "recordings",
                 record: bool = True, run_id: str | None = None, rig=None, keep_signals: bool = False,
                 ring_capacity: int | None = None, data_dirs=None):
        self.config = config
        self.data_dirs = data_dirs  # the only folders excitation.file may name (a server's); None: any file
        self.id = run_id or new_run_id(config.preset)
        self.record = record and out_dir is not None
        self.path = Path(out_dir) / f"{self.id}.mcap" if self.record else None
        self.state = "created"
        self.reason: str | None = None
        self.verdict = "created"
        self.cause: str | None = None
        self.metrics: dict = {}
        self.started_at: str | None = None
        self.refused: BaseException | None = None   # why the run could not be built, if it could not
        # the interlocks in force, once: the loop's par array and its limits in words
        self.safety_par = safety.make_par(config.rig, config.dt)
        self.limits = plan.safety_limits(config)
        self.actuator_limits = plan.actuator_limits(config)   # several actuators: each one's
        self._rig = rig
        self._simulated = rig_simulated(rig) if rig is not None else is_simulated(config.rig)
        self._stop = loop.new_stop()
        self._stop_reason: str | None = None
        self._listeners: list[Callable[[np.ndarray], None]] = []
        self._end_hooks: list[Callable[[dict], None]] = []
        # (kind, message, values) from other threads (deque: append and popleft are atomic), for the drain
        self._operator_events: deque[tuple] = deque()
        self._t_start = 0.0
        self._t_end: float | None = None
        self._link_error = None                  # the rig's RigLinkError, once its link was lost
        self._keep_signals = keep_signals
        self._ring_capacity = ring_capacity
        self._parts: Parts | None = None         # once built
        self._drain: Drain | None = None         # once running
        self._kept_after: dict | None = None     # the kept columns once the run ended
        self.waiting: str | None = None      # what the run waits for before its first step (OpenSees)
        self.opensees: dict | None = None    # the OpenSees session's counts, once it ended

    # --- control -----------------------------------------------------------
    def stop(self, reason: str = "stop requested") -> None:
        """Put the run into its safe state at the next step (hold the last
        command, ramp to the rest position); the run then ends ``stopped``.
        A run already in its safe state (a trip) goes on with it."""
        if self._stop[0] == 0:
            self._stop_reason = reason
            self._stop[0] = loop.STOP_REQUEST

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """The shortest way to rest that is never a jump: one step of hold,
        then a ramp at ``rig.safety.max_rate`` (or over
        ``rig.safety.emergency_ramp_time`` where no rate limit is set).
        Overrides a stop under way that has not reached the loop yet."""
        if self._stop[0] in (0, loop.STOP_REQUEST):
            self._stop_reason = reason
            self._stop[0] = loop.STOP_EMERGENCY

    def subscribe(self, listener: Callable[[np.ndarray], None]) -> None:
        """``listener(rows)`` is called from the draining thread with each new
        block of telemetry rows (columns as ``engine.telemetry.FIELDS``)."""
        self._listeners.append(listener)

    def on_end(self, hook: Callable[[dict], None]) -> None:
        """``hook(status)`` is called once the run has ended, with the final
        status, after the recording is finished and before anyone can see
        the final state (so whoever sees it sees what the hook did), from
        the thread that runs ``execute()``; also for a run refused while
        building (``refused``; its state stays ``created``).  A hook must
        not raise: what it raises is dropped."""
        self._end_hooks.append(hook)

    def acknowledge(self, message: str, values: dict) -> None:
        """An operator's acknowledgement of the run's alarms, from any
        thread: into its events (and recording) at the next drain."""
        self._operator_events.append(("acknowledge", message, values))

    # --- status ------------------------------------------------------------
    @property
    def final(self) -> bool:
        """Whether the run has ended: its state is final and its recording
        finished (the one place that decides it; ``outcome.is_final``)."""
        return outcome.is_final(self.state)

    @property
    def simulated(self) -> bool:
        """Whether the run's rig is simulated: the ``simulated`` attribute of
        the rig it built (before that, ``engine.rigs.is_simulated`` of its config)."""
        return self._parts.simulated if self._parts is not None else self._simulated

    @property
    def steps_done(self) -> int:
        return self._drain.steps_done if self._drain is not None else 0

    @property
    def events(self) -> list[dict]:
        return self._drain.events if self._drain is not None else []

    @property
    def kept(self) -> dict:
        """The kept columns (``engine.run.drain.KEPT``): the steps so far;
        after the run, empty unless ``keep_signals``."""
        if self._kept_after is not None:
            return self._kept_after
        return self._drain.kept if self._drain is not None else empty_columns()

    @property
    def progress(self) -> float:
        return min(1.0, self.steps_done / max(1, self.config.n_steps))

    def stop_plan(self, r_hold: float | None = None) -> dict:
        """What Stop and Emergency stop would do now from the command
        ``r_hold`` (m; None: at rest): ``engine.run.plan.stop_plan`` for the
        run's own interlocks and rig."""
        return plan.stop_plan(self.safety_par, self.config.dt, r_hold, plan.paced(self.config.mode, self.simulated))

    def stop_wait_s(self, emergency: bool = False) -> float:
        """Wall time the run may take to end once stopped now (``plan.stop_wait_s``)."""
        latest = self._drain.latest if self._drain is not None else {}
        return plan.stop_wait_s(self.stop_plan(latest.get("r")), emergency)

    def status(self) -> dict:
        """The run as it stands: state, progress, the latest values, the
        realtime health (``timing``), metrics and events."""
        end = self._t_end if self._t_end is not None else time.monotonic()
        verdict, cause, reason = self._live_verdict()
        d = self._drain
        margin = d.gate.margin if d is not None else None
        return {
            "id": self.id, "preset": self.config.preset, "state": self.state, "reason": reason,
            "verdict": verdict, "cause": cause,
            "progress": self.progress, "steps": self.steps_done, "n_steps": self.config.n_steps,
            "simulated_s": self.steps_done * self.config.dt,
            "elapsed_s": (end - self._t_start) if self._t_start else 0.0,
            "started_at": self.started_at, "latest": dict(d.latest) if d else {},
            "timing": dict(d.health.timing) if d else {},
            "stability": jsonable(margin.as_dict()) if margin else None,
            "metrics": self.metrics, "events": list(self.events),
            "recording": str(self.path) if self.path else None,
            "waiting": self.waiting, "opensees": self.opensees,
        }

    def _live_verdict(self) -> tuple[str, str | None, str | None]:
        """verdict, cause and reason now (``outcome.live_verdict`` while running)."""
        state, p, d = self.state, self._parts, self._drain
        if state != "running" or p is None or d is None:
            return self.verdict if state != "running" else "running", self.cause, self.reason
        return outcome.live_verdict(p.lp.state, self.config, self._stop_reason, d.recorder.error, d.gate.reason)

    def status_verdict(self) -> str:
        """The verdict now, cheaply (a stream checks it between messages)."""
        return self._live_verdict()[0]

    def _info(self, parts: Parts) -> dict:
        return {
            "run_id": self.id, "preset": self.config.preset, "version": __version__,
            "start_time": self.started_at, "mode": self.config.mode,
            "rig": getattr(parts.rig, "description", type(parts.rig).__name__),
            "excitation": parts.excitation.description,
            "substructure": parts.structure.description if parts.structure else None,
            "dt": self.config.dt, "n_steps": self.config.n_steps,
            "safety": safety.limits(self.config.rig, self.config.dt),
            "watchdog": plan.watchdog_limits(self.config),
        }

    # --- running -----------------------------------------------------------
    def execute(self) -> dict:
        """Build, run, drain and finish; returns ``status()`` at the end.

        Errors in the configuration or its files are raised before a file is
        created; an error once running ends the run ``failed`` with a
        finished recording."""
        try:
            parts = build(self.config, self.safety_par, self._stop, self._rig, self.data_dirs)
        except BaseException as exc:
            self._refuse(exc)
            raise
        self._parts = parts
        try:
            self.started_at = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
            try:
                drain = self._prepare(parts)
            except BaseException as exc:   # its file cannot be made: nothing moved
                self._refuse(exc)
                raise
            return self._execute(parts, drain)
        finally:
            parts.close()

    def _refuse(self, exc: BaseException) -> None:
        """The run could not start (a bad file or value, a rig that may not
        start, a file that cannot be made): it stays ``created``, ``refused``."""
        self.refused = exc
        self._ended(self.status())

    def _ended(self, final: dict) -> None:
        for hook in self._end_hooks:
            try:
                hook(final)
            except Exception:  # a hook must never keep a run from ending
                pass

    def _publish(self, state: str, reason: str | None, verdict: str, cause: str | None) -> None:
        """The run's end: the hooks with the final status, then the final
        state for everyone (the recording is finished by now)."""
        self._ended({**self.status(), "state": state, "reason": reason, "verdict": verdict, "cause": cause})
        self.verdict, self.cause = verdict, cause
        self.state, self.reason = state, reason

    def _open_recording(self, parts: Parts):
        if not self.record:
            return None
        from ..recording import RecordingWriter

        cfg = self.config
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return RecordingWriter(
            self.path, run_id=self.id, config=cfg.model_dump(mode="json"), info=self._info(parts),
            substructure=parts.structure is not None and parts.marths is None,
            actuators=cfg.rig.ACTUATORS,
            timing=cfg.mode == "realtime" or not parts.simulated,
            compensator=isinstance(cfg.compensator, AtsCompensator),
            opensees=parts.site is not None)

    def _write_failed(self) -> None:
        """A write error: the safe state at the next step (``engine.run.drain``)."""
        if self._stop[0] == 0:
            self._stop[0] = loop.STOP_WRITE_ERROR

    def _prepare(self, parts: Parts) -> Drain:
        """The recording, the ring and the drain, before anything moves."""
        cfg = self.config
        recorder = Recorder(self._open_recording(parts), self._write_failed, lambda: self.metrics)
        try:
            realtime = cfg.mode == "realtime"
            capacity = self._ring_capacity or (
                max(1 << 16, int(2 ** math.ceil(math.log2(max(1.0, 10.0 / cfg.dt))))) if realtime else 1 << 17)
            ring = loop.new_ring(capacity, width=N_FIELDS if parts.marths is None else N_FIELDS_WIDE)
            drain = Drain(cfg, ring, recorder, Health(cfg, timed=not parts.simulated),
                          StabilityGate(cfg, parts.stability, self._stop), parts.lp.state, self._listeners,
                          self._operator_events)
            if parts.marths is not None:   # an actuator may trip on its own limits; their sync, live
                drain.trip_where = lambda: parts.marths.trip_where
                drain.live = parts.marths.live_sync
            return drain
        except BaseException as exc:
            recorder.abandon(f"{type(exc).__name__}: {exc}", {})
            raise

    def _execute(self, parts: Parts, drain: Drain) -> dict:
        cfg = self.config
        recorder, ring = drain.recorder, drain.ring
        self._drain = drain
        worker_error: list[BaseException] = []
        # the loop's end, as an event: Thread.join and is_alive are not reliable
        # once a KeyboardInterrupt has interrupted a join
        finished = threading.Event()

        def work():
            try:
                if cfg.loop_cpu is not None:
                    os.sched_setaffinity(0, {cfg.loop_cpu})  # 0: this thread only, on Linux
                warm(parts, cfg.dt)
                self._loop(parts, ring)
            except BaseException as exc:  # reported by the draining thread
                worker_error.append(exc)
            finally:
                finished.set()

        self.state = self.verdict = "running"
        self._t_start = time.monotonic()
        worker = threading.Thread(target=work, name=f"eadc-loop-{self.id}", daemon=True)
        try:
            with self._interrupts():
                worker.start()
                while not finished.is_set():
                    finished.wait(0.005)  # the drain period: part of the delay to live viewers
                    drain.step()
                worker.join()
                drain.step()
            self._t_end = time.monotonic()
            self._finish(parts, drain, worker_error[0] if worker_error else None)
        except BaseException as exc:
            # the owner is gone: a simulated rig stops at once, a rig in Python
            # is still taken through its safe state, unrecorded
            self._stop[0] = loop.STOP_ABANDON
            finished.wait()
            self._t_end = time.monotonic()
            reason = f"{type(exc).__name__}: {exc}"
            recorder.abandon(reason, self.metrics)
            self._publish("failed", reason, "failed", "error")
            raise
        finally:
            drain.release()   # the loop has ended (joined, or finished waited for)
        return self.status()

    @contextmanager
    def _interrupts(self):
        """Ctrl-C while the run drains (the main thread only, as ``eadc run``):
        the first asks for the safe state; a second gives the run up
        (KeyboardInterrupt).  A handler rather than catching the exception,
        which could land between taking rows off the ring and recording them."""
        if threading.current_thread() is not threading.main_thread() or \
                signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            yield
            return

        def interrupted(signum, frame):
            if self._stop[0] != 0:
                raise KeyboardInterrupt
            self.stop("interrupted by the operator")

        signal.signal(signal.SIGINT, interrupted)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, signal.default_int_handler)

    def _loop(self, p: Parts, ring: loop.Ring) -> None:
        if p.site is not None:
            self.waiting = f"waiting for OpenSees on {p.site.host}:{p.site.port}"
            try:
                self.opensees = opensees_run.serve(p, ring, self._stop, self._substructure_stop,
                                                     self.config.substructure, self.subscribe)
            finally:
                self.waiting = None
            if p.lp.state[loop.L_END] == loop.END_NETWORK:
                self._link_error = p.rig.link_error()
            return
        loop.start_clock(p.lp, time.monotonic() + 0.001)
        if p.marths is not None:
            from ..marths.run import steps as marths_steps
            self._link_error = marths_steps(p, ring)
        elif p.compiled is not None:
            loop.run_steps(0, p.drive, p.est, p.ns, p.comp, p.compiled, p.lp, ring)
            if p.lp.state[loop.L_END] == loop.END_NETWORK:
                self._link_error = p.rig.link_error()
        else:
            self._link_error = python_loop(p, ring)

    def _substructure_stop(self, reason: str) -> None:
        """The external substructure cannot go on: the safe state, then
        ``aborted`` with ``reason`` (a stop already asked for keeps its own)."""
        if self._stop[0] == 0:
            self._stop_reason = reason
            self._stop[0] = loop.STOP_SUBSTRUCTURE

    def _finish(self, parts: Parts, drain: Drain, worker_error: BaseException | None) -> None:
        """The end state and reason, the closing events, the metrics, and the
        finished file; then only the summary stays in memory."""
        cfg = self.config
        ls = parts.lp.state
        recorder = drain.recorder
        n = drain.steps_done
        end = int(ls[loop.L_END])
        safe = ls[loop.L_SAFE] != 0
        n_test = int(ls[loop.L_SAFE_K0]) if safe else n  # the steps of the test itself
        if drain.overflowed():
            drain.add_event(n * cfg.dt, "recorder", "event table overflowed: later guard events were not kept",
                            {"events": int(drain.ring.ctrl[loop.RING_EVENTS])})
        cause = int(ls[loop.L_END_BEFORE]) if end == loop.END_NETWORK else end
        why = outcome.end_reason(ls, cause, cfg, self._stop_reason, recorder.error, drain.gate.reason,
                                 drain.trip_where())
        state, reason = outcome.end_state(ls, why, n_test, worker_error, recorder.error, self._link_error)
        if state == "aborted" and end == loop.END_NETWORK:
            k = int(ls[loop.L_LINK_K])
            exc = self._link_error
            drain.add_event(k * cfg.dt, "network", str(exc), {"step": k, **exc.values})
        if state == "stopped":
            drain.add_event(n * cfg.dt, "stop", reason, {"step": n_test, "steps": n})
        elif state == "aborted":
            drain.add_event(n * cfg.dt, "abort", reason, {"step": n_test, "steps": n})
        kept = {name: col[:n] for name, col in drain.kept.items()}
        try:
            self.metrics = outcome.run_metrics(cfg, kept, n, n_test)
            if parts.marths is not None:   # the benchmark's criteria (J1-J10, sync, realizable)
                self.metrics = parts.marths.metrics(self.metrics, n_test)
        except Exception as exc:  # noqa: BLE001 - a criterion's fault must not cost the run its end and its file
            self.metrics = {}
            drain.add_event(n * cfg.dt, "metrics", f"the run's metrics could not be computed ({type(exc).__name__}: "
                            f"{exc}); its signals are all in the file, and eadc export reads them",
                            {"step": n}, severity="warning")
        gate = drain.gate
        if gate.margin_min is not None:
            # the run's least margin (above 1: stable; None: stable whatever the delay)
            self.metrics["stability_margin"] = jsonable(gate.margin_min.margin)
        self.metrics["wall_s"] = (self._t_end or time.monotonic()) - self._t_start
        health = drain.health
        # the percentiles of the whole run, once: the metrics' and, for a run
        # no longer than the health's window, the health's last word too
        whole = outcome.percentiles(kept, slice(0, n), health.realtime, health.timed) if n > 0 else {}
        self.metrics.update(outcome.timing_metrics(cfg, ls, kept, n, health.timed, whole))
        health.final(kept, ls, n, whole)
        if state == "completed" and self.metrics.get("overruns"):
            reason = outcome.late_summary(self.metrics)
        if recorder.error is not None and state != "failed":  # the closing events met a full disk
            state, reason = "failed", outcome.write_failed(recorder.error)
        verdict, cause, reason = outcome.verdict(state, reason, ls, cause, cfg, self.metrics, recorder.error)
        # the verdict rides in the end record's metrics (docs/recording.md), not in the run's:
        # those are numbers, one column each in a campaign's results
        if not recorder.close(state, reason, {**self.metrics, "verdict": verdict, "cause": cause}):
            # the disk filled up at the very end
            state, reason = "failed", outcome.write_failed(recorder.error)
            verdict, cause = "failed", "recording-write"
        self._kept_after = kept if self._keep_signals else empty_columns()   # the file holds the rest
        # the final state is shown only once the file is finished, so whoever
        # sees "completed" can take the recording at once
        self._publish(state, reason, verdict, cause)


__all__ = ["Run", "new_run_id"]
