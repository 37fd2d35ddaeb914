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
"""
from __future__ import annotations

import math
import os
import secrets
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__, compensator, estimator, events, loop, metrics, opensees_run, safety, stability, substructure
from .config import ConfigError, RigConfig, RunConfig
from .jsonable import jsonable
from .rigs import RigLinkError, make_rig
from .rigs.compiled import parts as compiled_parts
from .rigs.simulated import SimulatedRig
from .signals import make_excitation
from .telemetry import COL

STATES = ("created", "running", "completed", "stopped", "aborted", "failed")
FINAL_STATES = STATES[2:]
# what the rig does or did (module docstring); a refinement of STATES
VERDICTS = ("created", "running", "safe-state", "completed", "completed-not-realtime", "stopped",
            "emergency-stopped", "aborted", "failed")
# a realtime run that completed is not real time past either of these (RTHS
# needs every step on its deadline: a late step is a delay the compensator
# did not model, a stretched test a slower loading than the record's)
NOT_REALTIME_LATE_PCT = 1.0      # % of the steps late
NOT_REALTIME_STRETCH_PCT = 1.0   # % of the test's length added by late steps
# the interlock a trip code names (engine.safety TRIP_*), for a run's cause
_TRIP_LIMITS = {safety.TRIP_NONFINITE_READING: "nonfinite-reading", safety.TRIP_Y: "max_y",
                safety.TRIP_F: "max_F", safety.TRIP_ERROR: "max_error",
                safety.TRIP_NONFINITE_COMMAND: "nonfinite-command", safety.TRIP_R: "max_r",
                safety.TRIP_RATE: "max_rate"}

# columns kept in memory for the metrics and the live status
_KEPT = ("t", "xg_dd", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true", "a_abs", "lateness", "rtt",
         "t_wall", "guards")
_MARGIN = COL["stability_margin"]
# what a saturation guard bit is called in a run's reason
_SATURATION_NAMES = ((loop.GUARD_RIG_SATURATED, "the rig reported valve saturation"),
                     (loop.GUARD_VELOCITY, "the command asked for more than rig.max_velocity"),
                     (loop.GUARD_SATURATED, "the command was at the stroke"))


HEALTH_PERIOD = 0.2  # s of wall time between two updates of the live realtime health


def watchdog_limits(cfg: RunConfig) -> dict | None:
    """The realtime watchdog's limits in force for ``cfg`` (None in fast mode)."""
    if cfg.mode != "realtime":
        return None
    return {"max_consecutive_overruns": cfg.watchdog_consecutive,
            "max_overrun_fraction": cfg.max_overrun_fraction,
            "overrun_window_steps": cfg.watchdog_window}


def new_run_id(preset: str | None) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-{preset or 'custom'}-{secrets.token_hex(4)}"  # runs back to back must not meet


@dataclass
class _Parts:
    """Everything a run needs, built and checked before it starts: the rig,
    and the kernels' arrays grouped as the step reads (``engine.loop``)."""

    excitation: object
    structure: object
    rig: object
    compiled: object      # engine.rigs.compiled.RigParts, or None: a rig in Python
    drive: loop.Drive
    est: loop.Estimator
    ns: loop.Substructure
    comp: loop.Compensator
    lp: loop.Loop
    stability: stability.StabilityMonitor | None  # RTHS runs: the live margin
    site: object = None   # engine.opensees.ElementSite: OpenSees integrates the structure


class Run:
    """One test.  ``execute()`` blocks until the run ends; ``stop()`` may be
    called from any thread at any step."""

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
        self._operator_events: list[tuple] = []   # (kind, message, values) from other threads, for the drain
        self.events: list[dict] = []
        self.metrics: dict = {}
        self.started_at: str | None = None
        self.steps_done = 0
        self._rig = rig
        self._stop = loop.new_stop()
        self._stop_reason: str | None = None
        self._listeners: list[Callable[[np.ndarray], None]] = []
        self._t_start = 0.0
        self._t_end: float | None = None
        self._lock = threading.Lock()
        self._link_error: RigLinkError | None = None
        self._write_error: OSError | None = None
        self._keep_signals = keep_signals
        self._ring_capacity = ring_capacity
        self._parts: _Parts | None = None
        self._latest: dict = {}
        self._timing: dict = {}
        self._late_max = 0.0
        self._health_at = -math.inf
        self.kept = {name: np.zeros(0) for name in _KEPT}
        self._margin: stability.Margin | None = None   # the latest
        self._margin_min: stability.Margin | None = None
        self._margin_value = math.nan                   # in the rows from the latest evaluation on
        self._next_check = 0                            # the step of the next evaluation
        self._stability_reason: str | None = None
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

    # --- status ------------------------------------------------------------
    @property
    def progress(self) -> float:
        return min(1.0, self.steps_done / max(1, self.config.n_steps))

    def status(self) -> dict:
        """The run as it stands: state, progress, the latest values, the
        realtime health (``timing``), metrics and events."""
        end = self._t_end if self._t_end is not None else time.monotonic()
        verdict, cause, reason = self._live_verdict()
        return {
            "id": self.id, "preset": self.config.preset, "state": self.state, "reason": reason,
            "verdict": verdict, "cause": cause,
            "progress": self.progress, "steps": self.steps_done, "n_steps": self.config.n_steps,
            "simulated_s": self.steps_done * self.config.dt,
            "elapsed_s": (end - self._t_start) if self._t_start else 0.0,
            "started_at": self.started_at, "latest": dict(self._latest), "timing": dict(self._timing),
            "stability": jsonable(self._margin.as_dict()) if self._margin else None,
            "metrics": self.metrics, "events": list(self.events),
            "recording": str(self.path) if self.path else None,
            "waiting": self.waiting, "opensees": self.opensees,
        }

    def _live_verdict(self) -> tuple[str, str | None, str | None]:
        """verdict, cause and reason now: a running run whose loop has
        entered its safe state is ``safe-state``, with why (read from the
        loop's state, so it shows before the drain brings the event)."""
        state, p = self.state, self._parts
        if state != "running" or p is None:
            return self.verdict if state != "running" else "running", self.cause, self.reason
        ls = p.lp.state
        if ls[loop.L_SAFE] == 0:
            return "running", None, None
        end = int(ls[loop.L_END])
        why = self._end_reason(ls, end) or "safe state"
        if ls[loop.L_EMERGENCY] != 0 and end == loop.END_STOP:
            why += "; emergency stop"
        return "safe-state", self._cause_of(ls, end), why

    def status_verdict(self) -> str:
        """The verdict now, cheaply (a stream checks it between messages)."""
        return self._live_verdict()[0]

    def acknowledge(self, message: str, values: dict) -> None:
        """An operator's acknowledgement of the run's alarms, from any
        thread: into its events (and recording) at the next drain."""
        with self._lock:
            self._operator_events.append(("acknowledge", message, values))

    # --- building ----------------------------------------------------------
    def _build(self) -> _Parts:
        cfg = self.config
        n = cfg.n_steps
        from_opensees = cfg.substructure.kind == "opensees"
        # OpenSees integrates the structure with its own record: the targets
        # it sends are written into the prescribed d as they come (engine.opensees_run)
        exc = make_excitation(cfg.excitation, cfg.dt, n, self.data_dirs) if not from_opensees \
            else opensees_run.targets(n, cfg.substructure)
        structure = substructure.make_structure(cfg.substructure)
        if structure is not None:
            limit = substructure.stable_dt(structure)
            if cfg.dt >= limit:
                raise ConfigError(f"dt = {cfg.dt} s is too large for central difference on this substructure: "
                                  f"it must be below {limit:.3g} s (T_min / pi)", key="dt", value=cfg.dt)
            ns_par, ns_state = substructure.make(structure, cfg.dt)
        else:
            ns_par, ns_state = np.zeros(0), np.zeros(0)
        x0, P0 = estimator.initial_state(cfg.estimator)
        comp_par, comp_state = compensator.make(cfg.compensator, cfg.dt, cfg.rig.stroke, cfg.estimator.discretisation,
                                               cfg.rig.safety.max_r, cfg.rig.safety.max_rate,
                                               cfg.rig.safety.max_error)
        safety_par = safety.make_par(cfg.rig, cfg.dt)
        # last: a network rig connects here, and is closed again if it may not start
        rig = self._rig if self._rig is not None else make_rig(cfg.rig, cfg.dt)
        try:
            self._check_start(rig, safety_par)
        except BaseException:
            rig.close()
            raise
        if cfg.loop_cpu is not None and (not hasattr(os, "sched_setaffinity") or cfg.loop_cpu >= os.cpu_count()):
            rig.close()
            raise ConfigError(f"loop_cpu = {cfg.loop_cpu} is not a CPU of this machine: allowed 0.."
                              f"{os.cpu_count() - 1} (Linux only), or none", key="loop_cpu", value=cfg.loop_cpu)
        site = None
        if from_opensees:
            try:
                site = opensees_run.listen(cfg.substructure, compiled_parts(rig))
            except BaseException:
                rig.close()
                raise
        if cfg.excitation.kind == "sine" and hasattr(rig, "set_reference_frequency"):
            rig.set_reference_frequency(cfg.excitation.frequency)
        realtime = cfg.mode == "realtime"
        monitor = stability.StabilityMonitor(structure, cfg.dt) if structure is not None else None
        # a fast run with the stability interlock waits at each evaluation
        # for the margin, so it cannot outrun the interlock (engine.loop)
        gate = monitor is not None and not realtime and cfg.rig.safety.min_stability_margin is not None
        if monitor is not None:
            self._next_check = monitor.every
            self._stop[1] = monitor.every
        # a rig that may be real gets its safe state paced at dt in every mode
        est = cfg.estimator
        lp = loop.new_loop(cfg.dt, n, realtime, not isinstance(rig, SimulatedRig), cfg.watchdog_consecutive,
                           cfg.watchdog_window, cfg.max_overrun_fraction, safety_par,
                           hold_on_saturation=est.hold_on_saturation, saturation_hold=est.saturation_hold,
                           max_velocity=cfg.rig.max_velocity, margin_gate=gate)._replace(stop=self._stop)
        return _Parts(
            excitation=exc, structure=structure, rig=rig, compiled=compiled_parts(rig),
            drive=loop.Drive(exc.xg_dd if exc.xg_dd is not None else np.zeros(0),
                             exc.d if exc.d is not None else np.zeros(0)),
            est=loop.Estimator(x0, P0, estimator.make_par(cfg.estimator, cfg.dt)),
            ns=loop.Substructure(ns_par, ns_state), comp=loop.Compensator(comp_par, comp_state), lp=lp,
            stability=monitor, site=site)

    @staticmethod
    def _check_start(rig, safety_par: np.ndarray) -> None:
        """A rig that reports where it is before the run (``initial_reading``,
        the network rig) must pass the reading interlocks with the command at
        rest (r = 0), or the run does not start: the first command would
        otherwise move it at once by the whole distance."""
        initial = getattr(rig, "initial_reading", None)
        if initial is None:
            return
        y0, F0 = initial
        code, a, b = safety.check_reading(safety_par, y0, F0, 0.0)
        if code != safety.TRIP_NONE:
            text, _ = safety.describe_trip(code, a, b)
            where = getattr(rig, "description", "the rig")
            raise ValueError(f"refusing to start on {where}: {text} before the first step (the test starts "
                             "from r = 0 m); bring the rig to its zero position, or check its offset and "
                             "the rig.safety limits")

    def _info(self, parts: _Parts) -> dict:
        return {
            "run_id": self.id, "preset": self.config.preset, "version": __version__,
            "start_time": self.started_at, "mode": self.config.mode,
            "rig": getattr(parts.rig, "description", type(parts.rig).__name__),
            "excitation": parts.excitation.description,
            "substructure": parts.structure.description if parts.structure else None,
            "dt": self.config.dt, "n_steps": self.config.n_steps,
            "safety": safety.limits(self.config.rig, self.config.dt),
            "watchdog": self._watchdog(),
        }

    def _watchdog(self) -> dict | None:
        return watchdog_limits(self.config)

    # --- running -----------------------------------------------------------
    def execute(self) -> dict:
        """Build, run, drain and finish; returns ``status()`` at the end.

        Errors in the configuration or its files are raised before a file is
        created; an error once running ends the run ``failed`` with a
        finished recording."""
        parts = self._build()
        try:
            return self._execute(parts)
        finally:
            if parts.site is not None:
                parts.site.close()   # the port is free again after the run
            close = getattr(parts.rig, "close", None)
            if close:
                close()

    def _execute(self, parts: _Parts) -> dict:
        cfg = self.config
        n = cfg.n_steps
        self.kept = {name: np.zeros(n) for name in _KEPT}  # grown by _drain for a safe state
        self._parts = parts
        self.started_at = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        writer = None
        if self.record:
            from .recording import RecordingWriter

            self.path.parent.mkdir(parents=True, exist_ok=True)
            writer = RecordingWriter(
                self.path, run_id=self.id, config=cfg.model_dump(mode="json"), info=self._info(parts),
                substructure=parts.structure is not None,
                timing=cfg.mode == "realtime" or not isinstance(parts.rig, SimulatedRig),
                compensator=cfg.compensator.kind == "ats")
        realtime = cfg.mode == "realtime"
        capacity = self._ring_capacity or (
            max(1 << 16, int(2 ** math.ceil(math.log2(max(1.0, 10.0 / cfg.dt))))) if realtime else 1 << 17)
        ring = loop.new_ring(capacity)
        self._event_capacity = ring.events.shape[0]
        worker_error: list[BaseException] = []
        # the loop's end, as an event: Thread.join and is_alive are not reliable
        # once a KeyboardInterrupt has interrupted a join
        finished = threading.Event()

        def work():
            try:
                if cfg.loop_cpu is not None:
                    os.sched_setaffinity(0, {cfg.loop_cpu})  # 0: this thread only, on Linux
                self._warm(parts)
                self._loop(parts, ring)
            except BaseException as exc:  # reported by the draining thread
                worker_error.append(exc)
            finally:
                finished.set()

        self.state = self.verdict = "running"
        self._t_start = time.monotonic()
        worker = threading.Thread(target=work, name=f"eadc-loop-{self.id}", daemon=True)
        drained_events = 0
        try:
            with self._interrupts():
                worker.start()
                while not finished.is_set():
                    finished.wait(0.005)  # the drain period: part of the delay to live viewers
                    drained_events, writer = self._drain(parts, ring, writer, drained_events)
                worker.join()
                drained_events, writer = self._drain(parts, ring, writer, drained_events)
            self._t_end = time.monotonic()
            self._finish(parts, ring, writer, worker_error)
        except BaseException as exc:
            # the owner is gone: a simulated rig stops at once, a rig in Python
            # is still taken through its safe state, unrecorded
            self._stop[0] = loop.STOP_ABANDON
            finished.wait()
            self._t_end = time.monotonic()
            reason = f"{type(exc).__name__}: {exc}"
            if writer is not None:
                try:
                    writer.close("failed", reason, self.metrics)
                except OSError:
                    pass
            self.state, self.reason, self.verdict, self.cause = "failed", reason, "failed", "error"
            raise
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

    def _warm(self, p: _Parts) -> None:
        """Load every kernel the loop calls before the clock starts, so step
        0 is not late by the time it takes to load them: the same calls on
        a loop of zero steps and on throwaway copies of the arrays."""
        lp = loop.new_loop(self.config.dt, 0, False, False, 0, 1, 1.0, p.lp.safety)
        ring = loop.new_ring(1, 1)
        if p.site is not None:
            # the split step (engine.opensees_run) on throwaway copies: step 0, then the end.
            # It reads and writes the rig, so a rig that may be real (the network
            # rig) is stood in for by a simulated one: nothing reaches the controller
            if isinstance(p.rig, SimulatedRig):
                rig = p.compiled._replace(state=p.compiled.state.copy(), rng=np.copy(p.compiled.rng))
            else:
                rig = compiled_parts(make_rig(RigConfig(), self.config.dt))
            est = loop.Estimator(p.est.x.copy(), p.est.P.copy(), p.est.par)
            comp = loop.Compensator(p.comp.par, p.comp.state.copy())
            ring = loop.new_ring(2, 1)
            pending = np.zeros(loop.N_PENDING)
            lp.par[loop.P_STEPS] = 1
            loop.begin_first(pending, rig, lp, ring)
            loop.step_to(0, 1, pending, p.drive, est, p.ns, comp, rig, lp, ring)
            opensees_run.warm(pending, p.drive, est, p.ns, comp, rig, lp, ring)
            return
        if p.compiled is not None:
            loop.run_steps(0, p.drive, p.est, p.ns, p.comp, p.compiled, lp, ring)
            return
        est = loop.Estimator(p.est.x.copy(), p.est.P.copy(), p.est.par)
        ns = loop.Substructure(p.ns.par, p.ns.state.copy())
        comp = loop.Compensator(p.comp.par, p.comp.state.copy())
        loop.begin_step(0, lp, ring)
        loop.guarded_step(0, 0.0, 0.0, p.drive, est, ns, comp, lp, ring.rows[0], ring, False)  # as _python_loop calls it
        loop.end_step(0, lp, ring.rows[0], ring, 0.0, math.nan, math.nan, True)

    def _loop(self, p: _Parts, ring: loop.Ring) -> None:
        if p.site is not None:
            self.waiting = f"waiting for OpenSees on {p.site.host}:{p.site.port}"
            try:
                self.opensees = opensees_run.serve(p, ring, self._stop, self._substructure_stop,
                                                     self.config.substructure)
            finally:
                self.waiting = None
            if p.lp.state[loop.L_END] == loop.END_NETWORK:
                self._link_error = p.rig.link_error()
            return
        loop.start_clock(p.lp, time.monotonic() + 0.001)
        if p.compiled is not None:
            loop.run_steps(0, p.drive, p.est, p.ns, p.comp, p.compiled, p.lp, ring)
            if p.lp.state[loop.L_END] == loop.END_NETWORK:
                self._link_error = p.rig.link_error()
        else:
            self._python_loop(p, ring)

    def _substructure_stop(self, reason: str) -> None:
        """The external substructure cannot go on: the safe state, then
        ``aborted`` with ``reason`` (a stop already asked for keeps its own)."""
        if self._stop[0] == 0:
            self._stop_reason = reason
            self._stop[0] = loop.STOP_SUBSTRUCTURE

    def _python_loop(self, p: _Parts, ring: loop.Ring) -> None:
        """The skeleton of ``engine.loop.run_steps`` for a rig that lives in
        Python: its read and write in Python around the same compiled
        pieces (``begin_step``, ``guarded_step``, ``end_step``).  A rig
        that cannot be reached any more (``RigLinkError`` from read or
        write) ends the loop at once with END_NETWORK; that step is not
        published."""
        rig, lp = p.rig, p.lp
        cap = ring.rows.shape[0]
        truth = getattr(rig, "truth", None)
        saturated = getattr(rig, "saturated", None)
        timed = hasattr(rig, "last_rtt")
        lp.state[loop.L_END] = loop.END_DONE
        k = 0
        while True:
            code = loop.begin_step(k, lp, ring)  # paces without the GIL: the drain runs meanwhile
            if code == loop.BEGIN_END:
                return
            if code == loop.BEGIN_WAIT:
                time.sleep(0.0005)
                continue
            row = ring.rows[k % cap]
            t0 = time.perf_counter()
            try:
                y, F = rig.read()
                tau_true, k_true = truth() if truth else (math.nan, math.nan)
                sat = bool(saturated()) if saturated else False
                r, done = loop.guarded_step(k, y, F, p.drive, p.est, p.ns, p.comp, lp, row, ring, sat)
                rig.write(r)
            except RigLinkError as exc:
                self._link_error = exc
                loop._link_lost(k, lp)
                return
            rtt = rig.last_rtt if timed else time.perf_counter() - t0
            if loop.end_step(k, lp, row, ring, rtt, tau_true, k_true, done):
                return
            k += 1

    def _drain(self, p: _Parts, ring: loop.Ring, writer, drained_events: int):
        """Move what the loop has written to the recording, the kept columns
        and the listeners; then free the ring space.  Returns the events
        drained and the writer, None once it failed: a write error puts the
        run into its safe state at the next step, and the run goes on to
        its end unrecorded (``_write_error``)."""
        ctrl = ring.ctrl
        written, consumed = int(ctrl[loop.RING_WRITTEN]), int(ctrl[loop.RING_CONSUMED])
        n_events = int(ctrl[loop.RING_EVENTS])
        # events first: they may explain the rows; the loop's and the
        # stability margin's in the order of their times
        pending = [(float(ring.events[i, 0]) * self.config.dt, (ring.events[i],))
                   for i in range(drained_events, min(n_events, ring.events.shape[0]))]
        block = None
        if written > consumed:
            block = ring.rows[np.arange(consumed, written) % ring.rows.shape[0]]
            ctrl[loop.RING_CONSUMED] = written
            self._keep(block, consumed, written, p)
            pending += [(e[0], e) for e in self._check_stability(p, block, consumed, written)]
        if self._operator_events:
            with self._lock:
                operator, self._operator_events = self._operator_events, []
            t_now = self.steps_done * self.config.dt
            pending += [(t_now, (t_now, *e, "info")) for e in operator]
        for _, event in sorted(pending, key=lambda item: item[0]):
            writer = self._add_event(event[0], writer, *event[1:])
        if writer is not None:
            try:
                writer.write_block(block) if block is not None else writer.tick()
            except OSError as exc:
                writer = self._recording_failed(exc, writer)
        if block is not None:
            for listener in self._listeners:
                try:
                    listener(block)
                except Exception:  # a listener must never end a run
                    pass
        return n_events, writer

    def _check_stability(self, p: _Parts, block: np.ndarray, consumed: int, written: int) -> list[tuple]:
        """The live stability margin (``engine.stability``), every
        ``stability.INTERVAL`` s of the test, from the kept y and F: into
        the block's ``stability_margin`` column, the status, events when it
        crosses 1, and the safe state when it falls below
        ``rig.safety.min_stability_margin``.  Opens the loop's gate to the
        next evaluation (fast mode with the interlock).  Returns the events
        as (t, kind, message, values)."""
        column = block[:, _MARGIN]
        column[:] = self._margin_value
        mon = p.stability
        events: list[tuple] = []
        if mon is None:
            return events
        self._latest["stability_margin"] = None  # set below once there is one
        ls = p.lp.state
        limit = self.config.rig.safety.min_stability_margin
        while self._next_check <= written:
            m = self._next_check
            self._next_check += mon.every
            in_test = m <= self.config.n_steps and not (ls[loop.L_SAFE] != 0 and m > ls[loop.L_SAFE_K0])
            if in_test:
                result = mon.evaluate(m * self.config.dt, self.kept["d"][:m], self.kept["y"][:m], self.kept["F"][:m])
                if result is not None:
                    events += self._stability_events(result, limit)
                    column[m - consumed:] = self._margin_value
            if self._stop[0] != loop.STOP_STABILITY:
                # the loop may run to the next evaluation.  A trip leaves the
                # gate shut: the loop, held before step m, meets the stop
                # there, whichever of the two flags it happens to read first
                self._stop[1] = self._next_check
        self._latest["stability_margin"] = jsonable(self._margin_value)
        return events

    def _stability_events(self, result: stability.Margin, limit: float | None) -> list[tuple]:
        """Keep a new margin; events where it crosses 1, the interlock below ``limit``."""
        before = self._margin
        out = []
        self._margin, self._margin_value = result, result.margin
        # the run's least, from metrics_start on as the other metrics (the
        # first windows are the start's small motion)
        if result.t >= self.config.metrics_start and (self._margin_min is None
                                                      or result.margin < self._margin_min.margin):
            self._margin_min = result
        values = {k: v for k, v in result.as_dict().items() if k != "t"}
        if before is None:
            out.append((result.t, "stability", f"live stability margin: {result.describe()}", values))
        elif result.margin < 1.0 <= before.margin:
            out.append((result.t, "stability", "the RTHS loop is predicted unstable (delay-induced): "
                        f"{result.describe()}", values))
        elif before.margin < 1.0 <= result.margin:
            out.append((result.t, "stability", f"the RTHS loop is predicted stable again: {result.describe()}",
                        values))
        if limit is not None and result.margin < limit and self._stop[0] == 0:
            self._stability_reason = (f"stability interlock: margin {result.margin:.3g} below "
                                      f"rig.safety.min_stability_margin = {limit:g} ({result.describe()})")
            out.append((result.t, "stability", self._stability_reason, values))
            self._stop[0] = loop.STOP_STABILITY
        return out

    def _recording_failed(self, exc: OSError, writer):
        """A write error (a full disk, a lost mount): the safe state at the
        next step, the file kept as far as it was flushed, no more writing."""
        self._write_error = exc
        if self._stop[0] == 0:
            self._stop[0] = loop.STOP_WRITE_ERROR
        try:
            writer.close("failed", f"the recording could not be written: {exc}", self.metrics)
        except OSError:
            pass  # the first error is the one reported
        return None

    def _keep(self, block: np.ndarray, consumed: int, written: int, p: _Parts) -> None:
        """The kept columns, the latest values and the realtime health."""
        if written > len(self.kept["t"]):  # the safe state runs past the test's steps
            size = max(written, int(1.5 * len(self.kept["t"])))
            self.kept = {name: np.concatenate((col, np.zeros(size - len(col))))
                         for name, col in self.kept.items()}
        for name in _KEPT:
            self.kept[name][consumed:written] = block[:, COL[name]]
        last = block[-1]
        latest = {name: float(last[COL[name]]) for name in ("tau_hat", "k_hat", "d", "r", "y", "F")}
        latest["tracking_error"] = latest["y"] - latest["d"]
        self._latest = jsonable(latest)  # JSON has no NaN: the safe state's d is None
        self.steps_done = written
        if self.config.mode == "realtime" or not isinstance(p.rig, SimulatedRig):
            self._late_max = max(self._late_max, float(np.max(block[:, COL["lateness"]])))
            # the percentiles over the last second are the drain's costliest work:
            # a few times a second is enough for a console, and keeps the drain
            # short (it shares a core with the rig's controller, or an emulator)
            now = time.monotonic()
            if now - self._health_at >= HEALTH_PERIOD or not self._timing:
                self._health_at = now
                self._timing = self._health(p, written)

    def _health(self, p: _Parts, n: int) -> dict:
        """Realtime health so far: overruns, lateness (p99 over the last
        second, worst of the run), the schedule's stretch, the round trip."""
        cfg, ls = self.config, p.lp.state
        recent = slice(max(0, n - max(1, int(round(1.0 / cfg.dt)))), n)
        out = {}
        if cfg.mode == "realtime":
            out = {"overruns": int(ls[loop.L_OVERRUNS]), "overrun_pct": 100.0 * ls[loop.L_OVERRUNS] / max(1, n),
                   "lateness_p99_us": float(np.percentile(self.kept["lateness"][recent], 99) * 1e6),
                   "lateness_max_us": self._late_max * 1e6, "stretched_s": float(ls[loop.L_STRETCH]),
                   **self._watchdog()}
        if not isinstance(p.rig, SimulatedRig):
            rtt = self.kept["rtt"][recent]
            out["rtt_p50_us"] = float(np.percentile(rtt, 50) * 1e6)
            out["rtt_p99_us"] = float(np.percentile(rtt, 99) * 1e6)
        return out

    def _add_event(self, row, writer, kind=None, message=None, values=None, severity=None):
        """An event of the loop's table (``row``: step, code, a, b), or one of
        the run's own (``row``: its time, s) with its kind and message.
        Returns the writer, None once a write failed."""
        if kind is None:
            event = {"t": float(row[0]) * self.config.dt,
                     **events.describe(int(row[1]), float(row[2]), float(row[3]),
                                       self.config.estimator.hold_on_saturation)}
        else:
            # JSON has no NaN: a non-finite reading becomes None
            event = {"t": row, "kind": kind, "severity": severity or events.SEVERITY.get(kind, "warning"),
                     "message": message, "values": jsonable(values or {})}
        # the wall clock when the event reached the run (within a drain
        # period of its step): what an operator compares with the room's clock
        event["wall"] = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        self.events.append(event)
        if writer is not None:
            try:
                writer.write_event(event["t"], event["kind"], event["message"], event["values"], event["severity"])
            except OSError as exc:
                writer = self._recording_failed(exc, writer)
        return writer

    def _finish(self, parts: _Parts, ring: loop.Ring, writer, worker_error) -> None:
        """The end state and reason, the closing events, the metrics, and the
        finished file; then only the summary stays in memory."""
        cfg = self.config
        ls = parts.lp.state
        n = self.steps_done
        end = int(ls[loop.L_END])
        safe = ls[loop.L_SAFE] != 0
        n_test = int(ls[loop.L_SAFE_K0]) if safe else n  # the steps of the test itself
        if int(ring.ctrl[loop.RING_EVENTS]) > self._event_capacity:
            writer = self._add_event(n * cfg.dt, writer, "recorder", "event table overflowed: later guard events were not kept",
                            {"events": int(ring.ctrl[loop.RING_EVENTS])})
        cause = int(ls[loop.L_END_BEFORE]) if end == loop.END_NETWORK else end
        why = self._end_reason(ls, cause)
        if worker_error:
            exc = worker_error[0]
            state, reason = "failed", f"{type(exc).__name__}: {exc}"
        elif self._write_error is not None:
            state, reason = "failed", f"the recording could not be written: {self._write_error}"
        elif end == loop.END_NETWORK:
            exc = self._link_error
            state, reason = "aborted", f"network rig: {exc}"
            if safe and why:
                reason += f" (during the safe state, entered at step {n_test} for: {why})"
            k = int(ls[loop.L_LINK_K])
            writer = self._add_event(k * cfg.dt, writer, "network", str(exc), {"step": k, **exc.values})
        elif end in (loop.END_STOP, loop.END_EMERGENCY):
            state, reason = "stopped", why
        elif end == loop.END_DONE:
            state, reason = "completed", None
        else:
            state, reason = "aborted", why
        if state == "stopped":
            writer = self._add_event(n * cfg.dt, writer, "stop", reason, {"step": n_test, "steps": n})
        elif state == "aborted":
            writer = self._add_event(n * cfg.dt, writer, "abort", reason, {"step": n_test, "steps": n})
        self.kept = {name: col[:n] for name, col in self.kept.items()}
        kept = {name: col[:n_test] for name, col in self.kept.items()}
        self.metrics = metrics.compute(kept, cfg.dt, cfg.metrics_start) if n_test > 1 else {"steps": n_test}
        self.metrics["steps"] = n
        if n_test < n:
            self.metrics["test_steps"] = n_test
            self.metrics["safe_state_steps"] = n - n_test
        if self._margin_min is not None:
            # the run's least margin (above 1: stable; None: stable whatever the delay)
            self.metrics["stability_margin"] = jsonable(self._margin_min.margin)
        self.metrics["wall_s"] = (self._t_end or time.monotonic()) - self._t_start
        self.metrics.update(self._timing_metrics(parts, n))
        if self._timing and n > 0:  # the live health is throttled: its last word is the whole run's
            self._timing = self._health(parts, n)
        if state == "completed" and self.metrics.get("overruns"):
            reason = self._late_summary()
        if self._write_error is not None and state != "failed":  # the closing events met a full disk
            state, reason = "failed", f"the recording could not be written: {self._write_error}"
        verdict, cause, reason = self._verdict(state, reason, ls, cause)
        if writer is not None:
            try:
                # the verdict rides in the end record's metrics (docs/recording.md), not in the run's:
                # those are numbers, one column each in a campaign's results
                writer.close(state, reason, {**self.metrics, "verdict": verdict, "cause": cause})
            except OSError as exc:  # the disk filled up at the very end
                self._write_error = exc
                state, reason = "failed", f"the recording could not be written: {exc}"
                verdict, cause = "failed", "recording-write"
        if not self._keep_signals:
            self.kept = {name: np.zeros(0) for name in _KEPT}  # the file holds the rest
        # the final state is shown only once the file is finished, so whoever
        # sees "completed" can take the recording at once
        self.verdict, self.cause = verdict, cause
        self.state, self.reason = state, reason

    def _verdict(self, state: str, reason: str | None, ls, end: int) -> tuple[str, str | None, str | None]:
        """The verdict, cause and reason of a run that ended ``state``
        (``end``: the END_* code that began its safe state)."""
        if state == "failed":
            return "failed", "recording-write" if self._write_error is not None else "error", reason
        if state == "stopped":
            emergency = end == loop.END_EMERGENCY or ls[loop.L_EMERGENCY] != 0
            return ("emergency-stopped" if emergency else "stopped"), \
                ("emergency-stop" if emergency else "stop"), reason
        if state == "aborted":
            return "aborted", "network" if int(ls[loop.L_END]) == loop.END_NETWORK else self._cause_of(ls, end), reason
        m = self.metrics
        if self.config.mode != "realtime" or "overrun_pct" not in m:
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
        return "completed-not-realtime", cause, f"not real time ({'; '.join(which)}): {self._late_summary()}"

    def _cause_of(self, ls, end: int) -> str | None:
        """The short tag of the rule that began the safe state (END_* ``end``)."""
        if end == loop.END_TRIP:
            return f"interlock:{_TRIP_LIMITS.get(int(ls[loop.L_TRIP]), 'trip')}"
        return {loop.END_STOP: "stop", loop.END_EMERGENCY: "emergency-stop",
                loop.END_OVERRUNS: "watchdog:max_consecutive_overruns",
                loop.END_LATE_FRACTION: "watchdog:max_overrun_fraction", loop.END_RING_FULL: "recorder",
                loop.END_WRITE_ERROR: "recording-write", loop.END_STABILITY: "interlock:min_stability_margin",
                loop.END_NETWORK: "network", loop.END_SUBSTRUCTURE: "substructure:opensees"}.get(end)

    def _timing_metrics(self, parts: _Parts, n: int) -> dict:
        """Realtime and network figures of the whole run."""
        cfg, ls = self.config, parts.lp.state
        out: dict = {}
        if cfg.mode == "realtime" and n > 0:
            late = self.kept["lateness"][:n]
            out["overruns"] = int(ls[loop.L_OVERRUNS])
            out["overrun_pct"] = 100.0 * ls[loop.L_OVERRUNS] / n
            out["lateness_p50_us"] = float(np.percentile(late, 50) * 1e6)
            out["lateness_p99_us"] = float(np.percentile(late, 99) * 1e6)
            out["lateness_max_us"] = float(np.max(late) * 1e6)
            # the test stretched where late steps moved the schedule (engine.loop)
            out["stretched_s"] = float(ls[loop.L_STRETCH])
            out["stretched_pct"] = 100.0 * ls[loop.L_STRETCH] / (n * cfg.dt)
            t_wall = self.kept["t_wall"][:n]
            out["min_step_gap_us"] = float(np.min(np.diff(t_wall)) * 1e6) if n > 1 else None
        if not isinstance(parts.rig, SimulatedRig) and n > 0:
            rtt = self.kept["rtt"][:n]
            out["rtt_p50_us"] = float(np.percentile(rtt, 50) * 1e6)
            out["rtt_p99_us"] = float(np.percentile(rtt, 99) * 1e6)
            out["rtt_max_us"] = float(np.max(rtt) * 1e6)
        return out

    def _late_summary(self) -> str:
        """The reason of a realtime run that completed with late steps."""
        m = self.metrics
        return (f"{m['overrun_pct']:.2g} % of steps late ({m['overruns']} of {m['steps']}; worst "
                f"{m['lateness_max_us'] / 1e3:.3g} ms); the test stretched by {m['stretched_s']:.3g} s")

    def _end_reason(self, ls, end: int) -> str | None:
        """Why the safe state began (the reason of a stopped or aborted run)."""
        cfg = self.config
        if end == loop.END_STOP:
            return self._stop_reason or "stop requested"
        if end == loop.END_EMERGENCY:
            return self._stop_reason or "emergency stop"
        if end == loop.END_TRIP:
            text, _ = safety.describe_trip(int(ls[loop.L_TRIP]), float(ls[loop.L_TRIP_A]), float(ls[loop.L_TRIP_B]))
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
            return f"the recording could not be written: {self._write_error}"
        if end == loop.END_STABILITY:
            return self._stability_reason
        if end == loop.END_SUBSTRUCTURE:
            return self._stop_reason
        return None
