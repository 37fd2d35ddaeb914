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
"""
from __future__ import annotations

import math
import secrets
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__, compensator, estimator, loop, metrics, safety, substructure
from .config import RunConfig
from .jsonable import jsonable
from .rigs import RigLinkError, make_rig
from .rigs.simulated import SimulatedRig
from .signals import make_excitation
from .telemetry import COL

STATES = ("created", "running", "completed", "stopped", "aborted", "failed")
FINAL_STATES = STATES[2:]

_EVENT_TEXT = {
    loop.EV_TAU_FLOOR: ("estimator-guard", "tau_hat reached the floor and is held there"),
    loop.EV_TAU_FLOOR_OFF: ("estimator-guard", "tau_hat left the floor"),
    loop.EV_K_FLOOR: ("estimator-guard", "k_hat reached the floor and is held there"),
    loop.EV_K_FLOOR_OFF: ("estimator-guard", "k_hat left the floor"),
    loop.EV_FROZEN: ("estimator-guard", "non-finite EKF result: estimates frozen at the last good ones"),
    loop.EV_FROZEN_OFF: ("estimator-guard", "EKF finite again: estimates released"),
    loop.EV_SATURATED: ("saturation", "command r saturated at the rig's stroke"),
    loop.EV_SATURATED_OFF: ("saturation", "command r back within the stroke"),
    loop.EV_OVERRUN_ABORT: ("overrun", "too many consecutive realtime overruns: run aborted"),
    loop.EV_RING_FULL: ("recorder", "the recorder fell behind the realtime loop: run aborted to lose no step"),
    loop.EV_SAFE_STATE: ("safe-state", "safe state: holding the command at r = {a:.6g} m, "
                         "then ramping to the rest position {b:.6g} m"),
    loop.EV_SAFE_DONE: ("safe-state", "safe state complete: command at the rest position {a:.6g} m"),
}
for _code in safety.TRIP_TEXT:
    _EVENT_TEXT[loop.EV_TRIP + _code] = ("interlock", None)  # text from safety.describe_trip
_EVENT_VALUES = {
    loop.EV_TAU_FLOOR: ("tau_hat", "k_hat"), loop.EV_TAU_FLOOR_OFF: ("tau_hat", "k_hat"),
    loop.EV_K_FLOOR: ("tau_hat", "k_hat"), loop.EV_K_FLOOR_OFF: ("tau_hat", "k_hat"),
    loop.EV_FROZEN: ("y", "innovation"), loop.EV_FROZEN_OFF: ("y", "innovation"),
    loop.EV_SATURATED: ("r", "d"), loop.EV_SATURATED_OFF: ("r", "d"),
    loop.EV_OVERRUN_ABORT: ("consecutive", "overruns"), loop.EV_RING_FULL: ("ring_rows", "unused"),
    loop.EV_SAFE_STATE: ("r_hold", "rest_position"), loop.EV_SAFE_DONE: ("r", "y"),
}
# columns kept in memory for the metrics and the live status
_KEPT = ("t", "xg_dd", "d", "r", "y", "tau_hat", "k_hat", "tau_true", "k_true", "a_abs", "lateness", "rtt")


def new_run_id(preset: str | None) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-{preset or 'custom'}-{secrets.token_hex(2)}"


@dataclass
class _Parts:
    """Everything a run needs, built and checked before it starts."""

    excitation: object
    structure: object
    rig: object
    xg_dd: np.ndarray
    d_in: np.ndarray
    ekf_x: np.ndarray
    ekf_P: np.ndarray
    ekf_par: np.ndarray
    ns_par: np.ndarray
    ns_state: np.ndarray
    comp_par: np.ndarray
    comp_state: np.ndarray
    safety_par: np.ndarray
    loop_state: np.ndarray = field(default_factory=lambda: np.zeros(loop.N_LOOP_STATE))


class Run:
    """One test.  ``execute()`` blocks until the run ends; ``stop()`` may be
    called from any thread at any step."""

    def __init__(self, config: RunConfig, out_dir: str | Path | None = "recordings",
                 record: bool = True, run_id: str | None = None, rig=None, data_dirs=None):
        self.config = config
        self.data_dirs = data_dirs  # the only folders excitation.file may name (a server's); None: any file
        self.id = run_id or new_run_id(config.preset)
        self.record = record and out_dir is not None
        self.path = Path(out_dir) / f"{self.id}.mcap" if self.record else None
        self.state = "created"
        self.reason: str | None = None
        self.events: list[dict] = []
        self.metrics: dict = {}
        self.started_at: str | None = None
        self.steps_done = 0
        self._rig = rig
        self._stop = np.zeros(1, dtype=np.int64)
        self._stop_reason: str | None = None
        self._listeners: list[Callable[[np.ndarray], None]] = []
        self._t_start = 0.0
        self._t_end: float | None = None
        self._lock = threading.Lock()
        self._link_failure: tuple[int, RigLinkError, int] | None = None  # step, error, END_* before it
        self.kept = {name: np.zeros(0) for name in _KEPT}

    # --- control -----------------------------------------------------------
    def stop(self, reason: str = "stop requested") -> None:
        """Put the run into its safe state at the next step (hold the last
        command, ramp to the rest position); the run then ends ``stopped``.
        A run already in its safe state (a trip) goes on with it."""
        if self._stop[0] == 0:
            self._stop_reason = reason
            self._stop[0] = loop.STOP_REQUEST

    def subscribe(self, listener: Callable[[np.ndarray], None]) -> None:
        """``listener(rows)`` is called from the draining thread with each new
        block of telemetry rows (columns as ``engine.telemetry.FIELDS``)."""
        self._listeners.append(listener)

    # --- status ------------------------------------------------------------
    @property
    def progress(self) -> float:
        return min(1.0, self.steps_done / max(1, self.config.n_steps))

    def status(self) -> dict:
        n = self.steps_done
        latest = {}
        if n > 0:
            for name in ("tau_hat", "k_hat", "d", "y"):
                latest[name] = float(self.kept[name][n - 1])
            latest["tracking_error"] = latest["y"] - latest["d"]
            # JSON has no NaN: the safe state's d or a non-finite reading is None
            latest = jsonable(latest)
        end = self._t_end if self._t_end is not None else time.monotonic()
        return {
            "id": self.id, "preset": self.config.preset, "state": self.state, "reason": self.reason,
            "progress": self.progress, "steps": n, "n_steps": self.config.n_steps,
            "simulated_s": n * self.config.dt,
            "elapsed_s": (end - self._t_start) if self._t_start else 0.0,
            "started_at": self.started_at, "latest": latest, "metrics": self.metrics,
            "events": list(self.events), "recording": str(self.path) if self.path else None,
        }

    # --- building ----------------------------------------------------------
    def _build(self) -> _Parts:
        cfg = self.config
        n = cfg.n_steps
        exc = make_excitation(cfg.excitation, cfg.dt, n, self.data_dirs)
        structure = substructure.make_structure(cfg.substructure)
        if structure is not None:
            limit = substructure.stable_dt(structure)
            if cfg.dt >= limit:
                raise ValueError(f"dt = {cfg.dt} s is too large for central difference on this substructure: "
                                 f"it must be below {limit:.3g} s (T_min / pi)")
            ns_par, ns_state = substructure.make(structure, cfg.dt)
        else:
            ns_par, ns_state = np.zeros(0), np.zeros(0)
        x0, P0 = estimator.initial_state(cfg.estimator)
        comp_par, comp_state = compensator.make(cfg.compensator, cfg.dt, cfg.rig.stroke)
        safety_par = safety.make_par(cfg.rig, cfg.dt)
        # last: a network rig connects here, and is closed again if it may not start
        rig = self._rig if self._rig is not None else make_rig(cfg.rig, cfg.dt)
        try:
            self._check_start(rig, safety_par)
        except BaseException:
            rig.close()
            raise
        if cfg.excitation.kind == "sine" and hasattr(rig, "set_reference_frequency"):
            rig.set_reference_frequency(cfg.excitation.frequency)
        return _Parts(
            excitation=exc, structure=structure, rig=rig,
            xg_dd=exc.xg_dd if exc.xg_dd is not None else np.zeros(0),
            d_in=exc.d if exc.d is not None else np.zeros(0),
            ekf_x=x0, ekf_P=P0, ekf_par=estimator.make_par(cfg.estimator, cfg.dt),
            ns_par=ns_par, ns_state=ns_state, comp_par=comp_par, comp_state=comp_state,
            safety_par=safety_par)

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
        }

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
            close = getattr(parts.rig, "close", None)
            if close:
                close()

    def _execute(self, parts: _Parts) -> dict:
        cfg = self.config
        n = cfg.n_steps
        self.kept = {name: np.zeros(n) for name in _KEPT}  # grown by _drain for a safe state
        self.started_at = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        writer = None
        if self.record:
            from .recording import RecordingWriter

            self.path.parent.mkdir(parents=True, exist_ok=True)
            writer = RecordingWriter(
                self.path, run_id=self.id, config=cfg.model_dump(mode="json"), info=self._info(parts),
                substructure=parts.structure is not None,
                timing=cfg.mode == "realtime" or not isinstance(parts.rig, SimulatedRig))
        realtime = cfg.mode == "realtime"
        capacity = max(1 << 16, int(2 ** math.ceil(math.log2(max(1.0, 10.0 / cfg.dt))))) if realtime else 1 << 17
        ring, events, ctrl = loop.new_ring(capacity)
        self._event_capacity = events.shape[0]
        worker_error: list[BaseException] = []
        # the loop's end, as an event: Thread.join and is_alive are not reliable
        # once a KeyboardInterrupt has interrupted a join
        finished = threading.Event()

        def work():
            try:
                self._loop(parts, ring, events, ctrl, realtime)
            except BaseException as exc:  # reported by the draining thread
                worker_error.append(exc)
            finally:
                finished.set()

        self.state = "running"
        self._t_start = time.monotonic()
        worker = threading.Thread(target=work, name=f"eadc-loop-{self.id}", daemon=True)
        drained_events = 0
        try:
            worker.start()
            while not finished.is_set():
                try:
                    finished.wait(0.005)  # the drain period: part of the delay to live viewers
                    drained_events = self._drain(ring, events, ctrl, writer, drained_events)
                except KeyboardInterrupt:
                    if self._stop[0] != 0:  # a second interrupt: give up the run
                        raise
                    self.stop("interrupted by the operator")  # the first goes through the safe state
            worker.join()
            drained_events = self._drain(ring, events, ctrl, writer, drained_events)
            self._t_end = time.monotonic()
            self._finish(parts, ctrl, writer, worker_error)
        except BaseException as exc:
            # the owner is gone: a simulated rig stops at once, a rig in Python
            # is still taken through its safe state, unrecorded
            self._stop[0] = loop.STOP_ABANDON
            finished.wait()
            self._t_end = time.monotonic()
            reason = f"{type(exc).__name__}: {exc}"
            if writer is not None:
                writer.close("failed", reason, self.metrics)
            self.state, self.reason = "failed", reason
            raise
        return self.status()

    def _loop(self, p: _Parts, ring, events, ctrl, realtime: bool) -> None:
        cfg = self.config
        t_origin = time.monotonic() + 0.001
        if isinstance(p.rig, SimulatedRig):
            loop.run_steps(0, cfg.n_steps, cfg.dt, realtime, t_origin, cfg.max_consecutive_overruns,
                           not realtime, p.xg_dd, p.d_in, p.ekf_x, p.ekf_P, p.ekf_par, p.ns_par, p.ns_state,
                           p.comp_par, p.comp_state, p.rig.kind_code, p.rig.state, p.rig.par, p.rig.rng,
                           p.safety_par, p.loop_state, ring, events, ctrl, self._stop)
        else:
            self._python_loop(p, ring, events, ctrl, realtime, t_origin)

    def _python_loop(self, p: _Parts, ring, events, ctrl, realtime: bool, t_origin: float) -> None:
        """The same steps for a rig that lives in Python (a network rig):
        read and write in Python around the compiled ``guarded_step``.

        Such a rig may be a real one, so its safe state is paced at dt in
        every mode (at least dt between two of its steps).  A rig that cannot
        be reached any more (``RigLinkError`` from read or write) ends the
        loop at once with END_NETWORK; that step is not published."""
        cfg = self.config
        cap = ring.shape[0]
        rig, dt, n = p.rig, cfg.dt, cfg.n_steps
        truth = getattr(rig, "truth", None)
        timed = hasattr(rig, "last_rtt")
        ls, sp, stop = p.loop_state, p.safety_par, self._stop
        c_rtt, c_tau, c_k, c_late = COL["rtt"], COL["tau_true"], COL["k_true"], COL["lateness"]
        nan = math.nan
        ls[loop.L_END] = loop.END_DONE
        last_start = -math.inf
        k = 0
        while True:
            if ls[loop.L_SAFE] == 0:
                if k >= n:
                    return
                if stop[0]:
                    loop.enter_safe_state(k, loop.END_STOP, sp, dt, ls, events, ctrl)
            while k - ctrl[loop.RING_CONSUMED] >= cap and stop[0] < loop.STOP_ABANDON:
                if realtime:
                    loop.ring_full(k, cap, sp, dt, ls, events, ctrl)
                time.sleep(0.0005)
            row = ring[k % cap]
            safe = ls[loop.L_SAFE] != 0
            release = t_origin + k * dt
            if realtime:
                if safe:
                    release = max(release, last_start + dt)
                start = loop.wait_until(release)  # compiled without the GIL: the drain runs meanwhile
            elif safe:
                start = loop.wait_until(last_start + dt)
            else:
                start = time.monotonic()
            last_start = start
            t0 = time.perf_counter()
            try:
                y, F = rig.read()
            except RigLinkError as exc:
                self._link_failure = (k, exc, int(ls[loop.L_END]))
                ls[loop.L_END] = loop.END_NETWORK
                return
            tau_true, k_true = truth() if truth else (nan, nan)
            r, done = loop.guarded_step(k, y, F, dt, p.xg_dd, p.d_in, p.ekf_x, p.ekf_P, p.ekf_par, p.ns_par,
                                        p.ns_state, p.comp_par, p.comp_state, sp, ls, row, events, ctrl)
            try:
                rig.write(r)
            except RigLinkError as exc:
                self._link_failure = (k, exc, int(ls[loop.L_END]))
                ls[loop.L_END] = loop.END_NETWORK
                return
            row[c_rtt] = rig.last_rtt if timed else time.perf_counter() - t0
            row[c_tau] = tau_true
            row[c_k] = k_true
            row[c_late] = start - release if realtime else 0.0
            ctrl[loop.RING_WRITTEN] = k + 1
            ls[loop.L_STEPS] = k + 1
            if done:
                return
            if realtime:
                loop.count_overrun(k, release, time.monotonic(), dt, cfg.max_consecutive_overruns, sp, ls,
                                   events, ctrl)
            k += 1

    def _drain(self, ring, events, ctrl, writer, drained_events: int) -> int:
        """Move what the loop has written to the recording, the kept columns
        and the listeners; then free the ring space."""
        written, consumed = int(ctrl[loop.RING_WRITTEN]), int(ctrl[loop.RING_CONSUMED])
        n_events = int(ctrl[loop.RING_EVENTS])
        # events first: they may explain the rows
        for i in range(drained_events, min(n_events, events.shape[0])):
            self._add_event(events[i], writer)
        if written > consumed:
            cap = ring.shape[0]
            idx = np.arange(consumed, written) % cap
            block = ring[idx]
            ctrl[loop.RING_CONSUMED] = written
            if writer is not None:
                writer.write_block(block)
            if written > len(self.kept["t"]):  # the safe state runs past the test's steps
                size = max(written, int(1.5 * len(self.kept["t"])))
                self.kept = {name: np.concatenate((col, np.zeros(size - len(col))))
                             for name, col in self.kept.items()}
            for name in _KEPT:
                self.kept[name][consumed:written] = block[:, COL[name]]
            self.steps_done = written
            for listener in self._listeners:
                try:
                    listener(block)
                except Exception:  # a listener must never end a run
                    pass
        elif writer is not None:
            writer.tick()
        return n_events

    def _add_event(self, row, writer, kind=None, message=None, values=None) -> None:
        cfg = self.config
        if kind is None:
            code = int(row[1])
            a, b = float(row[2]), float(row[3])
            kind, message = _EVENT_TEXT.get(code, ("event", f"event code {code}"))
            if code > loop.EV_TRIP:
                message, values = safety.describe_trip(code - loop.EV_TRIP, a, b)
            else:
                names = _EVENT_VALUES.get(code, ("a", "b"))
                values = {names[0]: a, names[1]: b}
                message = message.format(a=a, b=b)
            t = float(row[0]) * cfg.dt
        else:
            t = row
        values = jsonable(values or {})  # JSON has no NaN: a non-finite reading becomes None
        event = {"t": t, "kind": kind, "message": message, "values": values}
        self.events.append(event)
        if writer is not None:
            writer.write_event(event["t"], kind, message, values)

    def _finish(self, parts: _Parts, ctrl, writer, worker_error) -> None:
        """The end state and reason, the closing events, the metrics, and the
        finished file."""
        cfg = self.config
        ls = parts.loop_state
        n = self.steps_done
        end = int(ls[loop.L_END])
        safe = ls[loop.L_SAFE] != 0
        n_test = int(ls[loop.L_SAFE_K0]) if safe else n  # the steps of the test itself
        if int(ctrl[loop.RING_EVENTS]) > self._event_capacity:
            self._add_event(n * cfg.dt, writer, "recorder", "event table overflowed: later guard events were not kept",
                            {"events": int(ctrl[loop.RING_EVENTS])})
        cause = self._link_failure[2] if end == loop.END_NETWORK else end
        why = self._end_reason(ls, cause)
        if worker_error:
            exc = worker_error[0]
            state, reason = "failed", f"{type(exc).__name__}: {exc}"
        elif end == loop.END_NETWORK:
            k, exc, _ = self._link_failure
            state, reason = "aborted", f"network rig: {exc}"
            if safe and why:
                reason += f" (during the safe state, entered at step {n_test} for: {why})"
            self._add_event(k * cfg.dt, writer, "network", str(exc), {"step": k, **exc.values})
        elif end == loop.END_STOP:
            state, reason = "stopped", why
        elif end == loop.END_DONE:
            state, reason = "completed", None
        else:
            state, reason = "aborted", why
        if state == "stopped":
            self._add_event(n * cfg.dt, writer, "stop", reason, {"step": n_test, "steps": n})
        elif state == "aborted":
            self._add_event(n * cfg.dt, writer, "abort", reason, {"step": n_test, "steps": n})
        self.kept = {name: col[:n] for name, col in self.kept.items()}
        kept = {name: col[:n_test] for name, col in self.kept.items()}
        self.metrics = metrics.compute(kept, cfg.dt, cfg.metrics_start) if n_test > 1 else {"steps": n_test}
        self.metrics["steps"] = n
        if n_test < n:
            self.metrics["test_steps"] = n_test
            self.metrics["safe_state_steps"] = n - n_test
        self.metrics["wall_s"] = (self._t_end or time.monotonic()) - self._t_start
        if cfg.mode == "realtime" and n > 0:
            late = self.kept["lateness"][:n]
            self.metrics["overruns"] = int(ls[loop.L_OVERRUNS])
            self.metrics["overrun_pct"] = 100.0 * ls[loop.L_OVERRUNS] / n
            self.metrics["lateness_p50_us"] = float(np.percentile(late, 50) * 1e6)
            self.metrics["lateness_p99_us"] = float(np.percentile(late, 99) * 1e6)
            self.metrics["lateness_max_us"] = float(np.max(late) * 1e6)
        if not isinstance(parts.rig, SimulatedRig) and n > 0:
            rtt = self.kept["rtt"][:n]
            self.metrics["rtt_p50_us"] = float(np.percentile(rtt, 50) * 1e6)
            self.metrics["rtt_p99_us"] = float(np.percentile(rtt, 99) * 1e6)
            self.metrics["rtt_max_us"] = float(np.max(rtt) * 1e6)
        if writer is not None:
            writer.close(state, reason, self.metrics)
        # the final state is shown only once the file is finished, so whoever
        # sees "completed" can take the recording at once
        self.state, self.reason = state, reason

    def _end_reason(self, ls, end: int) -> str | None:
        """Why the safe state began (the reason of a stopped or aborted run)."""
        if end == loop.END_STOP:
            return self._stop_reason or "stop requested"
        if end == loop.END_TRIP:
            text, _ = safety.describe_trip(int(ls[loop.L_TRIP]), float(ls[loop.L_TRIP_A]), float(ls[loop.L_TRIP_B]))
            return f"interlock: {text}"
        if end == loop.END_OVERRUNS:
            return (f"{self.config.max_consecutive_overruns} consecutive realtime overruns "
                    "(max_consecutive_overruns)")
        if end == loop.END_RING_FULL:
            return "the recorder fell behind the realtime loop"
        return None
