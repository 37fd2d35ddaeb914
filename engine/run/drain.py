"""The drain: what the loop has written to its ring goes to the recording,
the kept columns, the live values, the health, the stability gate and the
listeners, in the thread that owns the run (never the loop's).

The drain owns the recording (``Recorder``).  A write that fails (a full
disk, a lost mount) is a state of the recorder, recorded once: its error is
kept, the run is asked for its safe state (``STOP_WRITE_ERROR``), the file
is closed as far as it was flushed, and nothing more is written; the run
goes on to its end unrecorded and ends ``failed``.
"""
from __future__ import annotations

from collections import deque
from datetime import datetime, timezone
from typing import Callable

import numpy as np

from .. import events as loop_events
from .. import loop
from ..jsonable import jsonable
from ..telemetry import COL
from .gate import StabilityGate
from .health import Health
from .outcome import write_failed

# columns kept in memory for the metrics and the live status
KEPT = ("t", "xg_dd", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true", "a_abs", "lateness", "rtt",
        "t_wall", "guards")


def empty_columns() -> dict:
    return {name: np.zeros(0) for name in KEPT}


class Recorder:
    """The run's MCAP writer (``engine.recording.RecordingWriter``, None:
    a run that records nothing) and its state: ``off``, ``open``,
    ``failed`` (``error`` says why) or ``closed``.

    ``on_failure()`` is called once, at the first failed write (the run's
    safe state); ``metrics()`` gives what the failed file's end record holds."""

    def __init__(self, writer, on_failure: Callable[[], None], metrics: Callable[[], dict]):
        self._writer = writer
        self._on_failure = on_failure
        self._metrics = metrics
        self.state = "off" if writer is None else "open"
        self.error: OSError | None = None

    def event(self, event: dict) -> None:
        if self.state == "open":
            self._write(self._writer.write_event, event["t"], event["kind"], event["message"], event["values"],
                        event["severity"])

    def rows(self, block: np.ndarray | None) -> None:
        """A block of telemetry rows; None: nothing new (the writer's clock ticks)."""
        if self.state == "open":
            self._write(self._writer.write_block, block) if block is not None else self._write(self._writer.tick)

    def close(self, state: str, reason: str | None, metrics: dict) -> bool:
        """The end record and the file's summary, if the file is open.
        False: a write error here (the disk filled up at the very end),
        which is the recorder's ``error`` from now on."""
        if self.state != "open":
            return True
        try:
            self._writer.close(state, reason, metrics)
        except OSError as exc:
            self.state, self.error = "failed", exc
            return False
        self.state = "closed"
        return True

    def abandon(self, reason: str, metrics: dict) -> None:
        """The run is given up (an error in the run itself): close the file
        ``failed`` if it is still open, whatever the disk says."""
        if self.state != "open":
            return
        self.state = "closed"
        try:
            self._writer.close("failed", reason, metrics)
        except OSError:
            pass   # the run's own error is the one reported

    def _write(self, write, *args) -> None:
        try:
            write(*args)
        except OSError as exc:
            self.state, self.error = "failed", exc
            self._on_failure()
            try:
                self._writer.close("failed", write_failed(exc), self._metrics())
            except OSError:
                pass  # the first error is the one reported


class Drain:
    """One run's drain: ``step()`` moves what is new in ``ring``; it keeps
    the columns of ``KEPT`` (``kept``), the latest values (``latest``), the
    events (``events``) and the steps drained (``steps_done``)."""

    def __init__(self, cfg, ring: loop.Ring, recorder: Recorder, health: Health, gate: StabilityGate,
                 ls: np.ndarray, listeners: list, operator: deque):
        self.cfg = cfg
        self.ring = ring
        self.recorder = recorder
        self.health = health
        self.gate = gate
        self.ls = ls
        self.listeners = listeners
        self.kept = {name: np.zeros(cfg.n_steps) for name in KEPT}  # grown for a safe state
        self.latest: dict = {}
        self.events: list[dict] = []
        self.steps_done = 0
        self.event_capacity = ring.events.shape[0]
        self._drained_events = 0
        # (kind, message, values) that other threads append (an operator's acknowledgement)
        self.operator = operator
        # the section of a trip's limit: an actuator's own (engine.marths.run) or rig.safety
        self.trip_where = lambda: "rig.safety"
        # what else the latest values hold, from the steps drained so far (engine.marths.run: the live sync)
        self.live = lambda steps: {}

    def step(self) -> None:
        """Move what the loop has written to the recording, the kept columns
        and the listeners; then free the ring space."""
        ring = self.ring
        ctrl = ring.ctrl
        written, consumed = int(ctrl[loop.RING_WRITTEN]), int(ctrl[loop.RING_CONSUMED])
        n_events = int(ctrl[loop.RING_EVENTS])
        # events first: they may explain the rows; the loop's and the
        # stability margin's in the order of their times
        pending = [(float(ring.events[i, 0]) * self.cfg.dt, (ring.events[i],))
                   for i in range(self._drained_events, min(n_events, self.event_capacity))]
        block = None
        if written > consumed:
            block = ring.rows[np.arange(consumed, written) % ring.rows.shape[0]]
            ctrl[loop.RING_CONSUMED] = written
            self._keep(block, consumed, written)
            pending += [(e[0], e) for e in self.gate.check(block, consumed, written, self.kept, self.ls, self.latest)]
        if self.operator:
            operator = []
            while self.operator:
                operator.append(self.operator.popleft())
            t_now = self.steps_done * self.cfg.dt
            pending += [(t_now, (t_now, *e, "info")) for e in operator]
        for _, event in sorted(pending, key=lambda item: item[0]):
            self.add_event(event[0], *event[1:])
        self.recorder.rows(block)
        if block is not None:
            for listener in self.listeners:
                try:
                    listener(block)
                except Exception:  # a listener must never end a run
                    pass
        self._drained_events = n_events

    def release(self) -> None:
        """Free the ring's rows and events once the loop has ended: a run's
        status outlives it in the server's runs table, its ring need not
        (27 MB at the default capacity; the soak test's RSS grew with every
        run while finished runs held theirs).  The counters stay."""
        r = self.ring
        self.ring = r._replace(rows=np.empty((0,) + r.rows.shape[1:], r.rows.dtype),
                               events=np.empty((0,) + r.events.shape[1:], r.events.dtype))

    def overflowed(self) -> bool:
        """Whether the loop's event table overflowed (later guard events lost)."""
        return int(self.ring.ctrl[loop.RING_EVENTS]) > self.event_capacity

    def add_event(self, row, kind=None, message=None, values=None, severity=None) -> None:
        """An event of the loop's table (``row``: step, code, a, b), or one of
        the run's own (``row``: its time, s) with its kind and message."""
        if kind is None:
            event = {"t": float(row[0]) * self.cfg.dt,
                     **loop_events.describe(int(row[1]), float(row[2]), float(row[3]),
                                            self.cfg.estimator.hold_on_saturation, self.trip_where())}
        else:
            # JSON has no NaN: a non-finite reading becomes None
            event = {"t": row, "kind": kind, "severity": severity or loop_events.SEVERITY.get(kind, "warning"),
                     "message": message, "values": jsonable(values or {})}
        # the wall clock when the event reached the run (within a drain
        # period of its step): what an operator compares with the room's clock
        event["wall"] = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        self.events.append(event)
        self.recorder.event(event)

    def _keep(self, block: np.ndarray, consumed: int, written: int) -> None:
        """The kept columns, the latest values and the realtime health."""
        if written > len(self.kept["t"]):  # the safe state runs past the test's steps
            size = max(written, int(1.5 * len(self.kept["t"])))
            self.kept = {name: np.concatenate((col, np.zeros(size - len(col))))
                         for name, col in self.kept.items()}
        for name in KEPT:
            self.kept[name][consumed:written] = block[:, COL[name]]
        last = block[-1]
        latest = {name: float(last[COL[name]]) for name in ("tau_hat", "k_hat", "d", "r", "y", "F")}
        latest["tracking_error"] = latest["y"] - latest["d"]
        latest.update(self.live(written))   # several actuators: their synchronisation now
        self.latest = jsonable(latest)  # JSON has no NaN: the safe state's d is None
        self.steps_done = written
        self.health.update(block, self.kept, self.ls, written)
