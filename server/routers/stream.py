"""The live stream of a run: a WebSocket that pushes the run's status and
its tap's windows (``server.tap``) at the client's rate.

Each client reads the run's tap with its own cursor: a slow client only
gets bigger messages later, it never slows the tap, the run's draining
thread or the loop, and it loses nothing the tap holds (the whole run at
display resolution).  At most ``--max-stream-clients`` clients stream at
once; together they share a fixed message rate (``RunService.stream_rate``),
so viewers cannot take the loop's CPU however many connect.

Messages, JSON, on ``/api/runs/{id}/stream?rate=20[&peaks=true]``::

    {"type": "samples", "t": [...], "d": [...], "r": [...], "y": [...], "F": [...],
     "xg_dd": [...], "tau_hat": [...], "k_hat": [...], "tau_true": [...], "k_true": [...],
     "lateness": [...], "rtt": [...], "stability_margin": [...], "target": [...], "every": m, "dt": dt,
     "last_step": k, "last_t": t_k, "step_wall": s, "wall": s, "lost": n,
     "min": {...}, "max": {...}, "peak": {...}}        (min, max, peak: with peaks=true)
    a run with two actuators adds, after "target": "d_2", "r_2", "y_2", "F_2", "tau_hat_2",
     "k_hat_2", "X_target", "theta_target", "X", "theta", "X_error", "theta_error" (also in
     min and max), and to peak "abs_r_2", "abs_y_2", "abs_F_2", "abs_error_2", "rate_2"
    {"type": "status", ...GET /api/runs/{id} without "events" and "config"...,
     "n_events": n, "new_events": [events since this client's previous status]}

Each sample is the first step of a window of ``every`` steps; ``min`` and
``max`` hold each signal's extremes over the window, so no peak is lost
between samples; ``peak`` the window's maxima of what the interlocks check
(``server.tap.DERIVED``: abs_r, abs_y, abs_F, abs_error = |r_{k-1} - y_k|,
rate = |r_k - r_{k-1}| / dt), which the dashboard's margin bars show; with
two actuators actuator 2's the same from its own columns, and the DOFs'
imposed-minus-asked errors ``X_error`` = X - X_target, ``theta_error`` =
theta - theta_target, whose window min and max bound the error's peak
(``server.tap``, ``WIDE``).  ``step_wall`` is the wall clock (s since the epoch) at
which the loop ran step ``last_step`` (realtime runs: the paced release
time plus the step's lateness; fast runs: when the step's block left the
loop's ring), ``wall`` when the message was made: ``receive time -
step_wall`` is the delay from the loop to the client.  ``lost``: windows
this client did not get (only when a long run coarsened its tap between two
of its reads).  NaN (e.g. tau_true on a real rig) is sent as null.  After
the run ends the last samples and the final status are sent and the socket
is closed (code 1000).  An unknown run gets ``{"type": "error"}`` and code
4404; a client over the limit ``{"type": "error"}`` and code 1013 (try
again later); a ``rate`` or ``peaks`` out of range ``{"type": "error",
"key": "rate", "message": ...}`` and code 4422, its reason naming the
parameter and its range (a cross-site page is refused before the
handshake, with 403).
"""
from __future__ import annotations

import asyncio
import json
import math
import time

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect

from ..deps import get_runs
from ..errors import NotFound
from ..services import RunService
from ..services.runs import TooManyClients
from ..tap import ANY_INDEX, COLUMNS, DERIVED, DERIVED_2, SYNC, WIDE_COLUMNS, Windows, json_list

_MAX_PER_MESSAGE = 2000
_VERDICT_POLL_S = 0.01   # how often a waiting stream looks for a new verdict
_FULL = "too many stream clients"

router = APIRouter(tags=["runs"])


def samples_message(w: Windows, expected_k: int, dt: float, peaks: bool) -> dict:
    """The ``samples`` message for windows ``w``; ``expected_k``: the step
    this client's next window would start at (-1 before the first)."""
    # a run with two actuators: actuator 2's and the DOFs' after actuator 1's (a
    # one-actuator run's message keeps exactly its keys)
    columns = COLUMNS + (WIDE_COLUMNS + SYNC if w.wide else ())
    derived = DERIVED + (DERIVED_2 if w.wide else ())
    msg: dict = {"type": "samples"}
    for name in columns:
        msg[name] = json_list(w.value[:, ANY_INDEX[name]])
    if peaks:
        msg["min"] = {name: json_list(w.lo[:, ANY_INDEX[name]]) for name in columns}
        msg["max"] = {name: json_list(w.hi[:, ANY_INDEX[name]]) for name in columns}
        msg["peak"] = {name: json_list(w.hi[:, ANY_INDEX[name]]) for name in derived}
    msg["every"] = w.every
    msg["dt"] = dt
    msg["last_step"] = int(w.k[-1])
    msg["last_t"] = msg["t"][-1]
    msg["step_wall"] = float(w.wall[-1])
    msg["lost"] = max(0, int(w.k[0] - expected_k) // w.every) if expected_k >= 0 else 0
    msg["wall"] = time.time()
    return msg


@router.websocket("/api/runs/{run_id}/stream")
async def stream(websocket: WebSocket, run_id: str, runs: RunService = Depends(get_runs)):
    """Status and the tap's windows of a run, pushed ``rate`` times a second
    (query: ``rate``, 0 < rate <= 100 messages per second, default 20;
    ``peaks``, true or false)."""
    await websocket.accept()
    try:
        rate, peaks = stream_query(websocket.query_params)
    except BadQuery as exc:   # after the handshake, so it reads unlike a refused origin (403)
        await websocket.send_json({"type": "error", "key": exc.key, "message": str(exc)})
        await websocket.close(code=4422, reason=str(exc)[:120])
        return
    try:
        entry = runs.entry(run_id)
    except NotFound as exc:
        await websocket.send_json({"type": "error", "message": str(exc)})
        await websocket.close(code=4404, reason="unknown run")
        return
    try:
        with runs.stream_seat():
            await _push(websocket, runs, entry, rate, peaks)
    except TooManyClients:
        limit = runs.settings.max_stream_clients
        await websocket.send_json({"type": "error", "message": (
            f"{_FULL}: this server streams to {limit} at once (eadc serve --max-stream-clients {limit}); "
            "close another dashboard or viewer, or poll GET /api/runs/{id} instead")})
        await websocket.close(code=1013, reason=f"{_FULL} ({limit})")
    except (WebSocketDisconnect, RuntimeError, ConnectionError):
        return  # the client went away


class BadQuery(ValueError):
    """A query parameter of the stream out of its range; ``key`` names it."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


MAX_RATE = 100.0


def stream_query(query) -> tuple[float, bool]:
    """``rate`` and ``peaks`` of a stream's query, or ``BadQuery``."""
    text = query.get("rate", "20")
    try:
        rate = float(text)
    except ValueError:
        rate = math.nan
    if not 0 < rate <= MAX_RATE:
        raise BadQuery("rate", f"rate = {text[:20]}: allowed 0 < rate <= {MAX_RATE:g} (messages per second)")
    peaks = query.get("peaks", "false").lower()
    if peaks not in _YES + _NO:
        raise BadQuery("peaks", f"peaks = {peaks[:20]}: allowed true or false")
    return rate, peaks in _YES


_YES, _NO = ("true", "1", "yes", "on"), ("false", "0", "no", "off")   # as FastAPI reads a boolean query


async def _push(websocket: WebSocket, runs: RunService, entry, rate: float, peaks: bool) -> None:
    tap = entry.tap
    dt = entry.run.config.dt
    cursor, expected, n_events = -1, -1, 0
    loop = asyncio.get_running_loop()
    while True:
        tick = loop.time()
        finished = entry.done.is_set()   # read first: once done, every window is in the tap
        while tap is not None and len(w := tap.since(cursor, _MAX_PER_MESSAGE)):
            await websocket.send_text(json.dumps(samples_message(w, expected, dt, peaks)))
            cursor, expected = int(w.k[-1]), int(w.k[-1]) + w.every
            if len(w) < _MAX_PER_MESSAGE:
                break
        status = runs.status(entry, config=False)
        events = status.pop("events")
        status = {"type": "status", **status, "n_events": len(events), "new_events": events[n_events:]}
        n_events = len(events)
        await websocket.send_text(json.dumps(status))
        if finished or runs.closing:
            await websocket.close(code=1000)
            return
        period = 1.0 / runs.stream_rate(rate)
        # wait for the next message, but a change of verdict (a trip: the
        # safe state began) goes out at once, not up to a period later
        verdict = status["verdict"]
        while (left := period - (loop.time() - tick)) > 0:
            await asyncio.sleep(min(left, _VERDICT_POLL_S))
            if entry.run.status_verdict() != verdict:
                break
