"""The live stream of a run for the dashboard: a WebSocket that pushes the
run's status and decimated signals at a configurable rate.

The run's listener (``SampleBuffer.listener``, called by the engine's
draining thread with each block of telemetry rows) only keeps every m-th row
and appends it to a bounded ``collections.deque``.  Each client reads from
there at its own pace: a slow client loses the oldest samples (its next
message says how many), it never slows the draining thread, and the loop
itself never waits on either.  The run's MCAP file gets every step anyway.

Messages, JSON, on ``/api/runs/{id}/stream?rate=20``::

    {"type": "samples", "t": [...], "d": [...], "r": [...], "y": [...], "F": [...],
     "tau_hat": [...], "k_hat": [...], "tau_true": [...], "k_true": [...], "stability_margin": [...],
     "last_step": k, "last_t": t_k, "step_wall": s, "wall": s, "lost": n}
    {"type": "status", ...GET /api/runs/{id} without "events"...,
     "n_events": n, "new_events": [events since this client's previous status]}

``step_wall`` is the wall clock (s since the epoch) at which the loop ran
step ``last_step`` (realtime runs: the paced release time plus the step's
lateness; fast runs: when the step's block left the loop's ring), ``wall``
when the message was made: ``receive time - step_wall`` is the delay from
the loop to the client.  NaN (e.g. tau_true on a real rig) is sent as null.
After the run ends the last samples and the final status are sent and the
socket is closed (code 1000).  An unknown run gets ``{"type": "error"}`` and
code 4404.  ``stability_margin`` is the live margin of an RTHS run in force
at each sample (``engine.stability``; null before the first estimate, without
a substructure, or where the loop is stable whatever the delay).
"""
from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import deque

import numpy as np
from fastapi import APIRouter, Depends, Query, WebSocket, WebSocketDisconnect

from engine.telemetry import COL

from .deps import get_service
from .errors import NotFound

SIGNALS = ("t", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true", "stability_margin")
_COLS = [COL[name] for name in SIGNALS]
_LATE = COL["lateness"]
_MAX_PER_MESSAGE = 2000

router = APIRouter(tags=["runs"])


class SampleBuffer:
    """Decimated telemetry of one run: every ``m``-th step, the newest
    ``maxlen`` of them.  Entries are ``(k, t, d, r, y, F, tau_hat, k_hat,
    tau_true, k_true, stability_margin, step_wall)``."""

    def __init__(self, dt: float, points_per_s: float, realtime: bool, seconds: float = 30.0):
        self.dt = dt
        self.every = max(1, int(round(1.0 / (dt * points_per_s))))
        self.realtime = realtime
        self.samples: deque[tuple] = deque(maxlen=max(64, int(seconds / (dt * self.every))))
        self._lock = threading.Lock()
        self._seen = 0                 # steps received so far
        self._origin = math.inf        # realtime: wall clock of step 0's release, estimated

    def listener(self, rows: np.ndarray) -> None:
        """Called by the run's draining thread with each block of rows."""
        now = time.time()
        first, n = self._seen, len(rows)
        self._seen += n
        if n == 0:
            return
        k = np.arange(first, first + n)
        if self.realtime:
            # the last row was written just before the drain read it: an upper
            # bound on the origin, which the minimum over blocks tightens
            self._origin = min(self._origin, now - k[-1] * self.dt - rows[-1, _LATE])
        keep = k % self.every == 0
        if not keep.any():
            return
        ks = k[keep]
        sel = rows[keep]
        wall = self._origin + ks * self.dt + sel[:, _LATE] if self.realtime else np.full(len(ks), now)
        data = np.column_stack([ks, sel[:, _COLS], wall]).tolist()
        entries = [tuple(row) for row in data]
        with self._lock:
            self.samples.extend(entries)

    def since(self, last_k: int, limit: int = _MAX_PER_MESSAGE) -> list[tuple]:
        """Entries after step ``last_k``, oldest first, at most ``limit``."""
        out = []
        with self._lock:
            for entry in reversed(self.samples):
                if entry[0] <= last_k:
                    break
                out.append(entry)
        out.reverse()
        return out[:limit]


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def samples_message(entries: list[tuple], last_k: int, every: int) -> dict:
    """The ``samples`` message for ``entries`` (after step ``last_k``)."""
    columns = list(zip(*entries))
    msg: dict = {"type": "samples"}
    for i, name in enumerate(SIGNALS, start=1):
        msg[name] = [_finite(v) for v in columns[i]]
    last = entries[-1]
    msg["last_step"] = int(last[0])
    msg["last_t"] = last[1]
    msg["step_wall"] = last[-1]
    msg["lost"] = max(0, int(entries[0][0] - last_k) // every - 1) if last_k >= 0 else 0
    msg["wall"] = time.time()
    return msg


@router.websocket("/api/runs/{run_id}/stream")
async def stream(websocket: WebSocket, run_id: str,
                 rate: float = Query(20.0, gt=0, le=100, description="messages per second"),
                 service=Depends(get_service)):
    """Status and decimated signals of a run, pushed ``rate`` times a second."""
    await websocket.accept()
    try:
        entry = service.entry(run_id)
    except NotFound as exc:
        await websocket.send_json({"type": "error", "message": str(exc)})
        await websocket.close(code=4404, reason="unknown run")
        return
    buffer: SampleBuffer = entry.buffer
    period = 1.0 / rate
    last_k, n_events = -1, 0
    loop = asyncio.get_running_loop()
    try:
        while True:
            tick = loop.time()
            finished = entry.done.is_set()   # read first: once done, every sample is in the buffer
            while entries := buffer.since(last_k):
                await websocket.send_text(json.dumps(samples_message(entries, last_k, buffer.every)))
                last_k = int(entries[-1][0])
                if len(entries) < _MAX_PER_MESSAGE:
                    break
            status = service.status(entry)
            events = status.pop("events")
            status = {"type": "status", **status, "n_events": len(events), "new_events": events[n_events:]}
            n_events = len(events)
            await websocket.send_text(json.dumps(status))
            if finished or service.closing:
                await websocket.close(code=1000)
                return
            await asyncio.sleep(max(0.0, period - (loop.time() - tick)))
    except (WebSocketDisconnect, RuntimeError, ConnectionError):
        return  # the client went away
