"""A run in Rerun: the blueprint, live logging and the replay of recordings.

One Rerun recording per run (application ``eadc-lab``, recording id = run id,
name = live or replay, preset and start time), on a duration timeline ``t`` (simulated time,
s).  Signals go in columns (``send_columns``), in batches: a live run's from
its ``server.tap.LiveTap`` (the display resolution, the same windows the
WebSocket stream gets), a replay's from the file with the same windows; the
MCAP recording keeps every step.

Entities, in the dashboard's units (ms, mm, kN), each panel's title
naming its unit::

    tau/tau_hat, tau/tau_true      ms
    k/k_hat, k/k_true              -
    displacement/d, /r, /y         mm
    error/y_minus_d                mm
    xy/r_y/points                  (r, y) mm
    xy/d_y/points                  (d, y) mm
    xy/F_y/points                  (y mm, F kN)

A panel without data is left out: the true values on a real rig, the F-y
diagram on a rig that reports no force (``engine.rigs.reports_force``).
"""
from __future__ import annotations

import logging
import math
import secrets
import socket
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

# the replay command lives in server.replay_cli, which needs no Rerun SDK;
# its names stay importable from here
from .replay_cli import DEFAULT_GRPC_URL, ReplayError, add_replay_parser, cmd_replay  # noqa: F401
from .replay_cli import speed_factor as _speed
from rerun_bindings import flush_and_cleanup_orphaned_recordings

from engine.rigs import is_simulated, reports_force

from .tap import LiveTap

__all__ = ["APP_ID", "DEFAULT_GRPC_URL", "LiveLogger", "ReplayError", "add_replay_parser",
           "blueprint", "cmd_replay", "recording_name", "replay"]

APP_ID = "eadc-lab"
TIMELINE = "t"
log = logging.getLogger(__name__)
WINDOW_S = 10.0          # the scrolling window of a live view, s of simulated time

# the signals the view needs, in this order in a replay's rows
_NAMES = ("t", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true")
_I = {name: i for i, name in enumerate(_NAMES)}
_BATCH = 5000     # windows per send_columns call

MS = MM = 1e3         # s -> ms, m -> mm
KN = 1e-3             # N -> kN
# entity -> (column, scale, legend name, colour); the true values only where simulated
_SERIES = {
    "tau/tau_hat": ("tau_hat", MS, "tau_hat (ms)", (230, 80, 60)),
    "tau/tau_true": ("tau_true", MS, "tau true (ms)", (160, 160, 160)),
    "k/k_hat": ("k_hat", 1.0, "k_hat", (60, 140, 230)),
    "k/k_true": ("k_true", 1.0, "k true", (160, 160, 160)),
    "displacement/d": ("d", MM, "d desired (mm)", (120, 200, 90)),
    "displacement/r": ("r", MM, "r command (mm)", (240, 180, 50)),
    "displacement/y": ("y", MM, "y measured (mm)", (60, 140, 230)),
}
_TRUE = ("tau/tau_true", "k/k_true")
_ERROR = ("error/y_minus_d", "y - d (mm)", (210, 70, 170))
# entity -> (x column, x scale, y column, y scale, colour)
_XY = {
    "xy/r_y/points": ("r", MM, "y", MM, (240, 180, 50)),
    "xy/d_y/points": ("d", MM, "y", MM, (120, 200, 90)),
    "xy/F_y/points": ("y", MM, "F", KN, (200, 120, 220)),
}
_FORCE = ("xy/F_y/points",)


def blueprint(simulated: bool, window_s: float | None = WINDOW_S, force: bool = True) -> rrb.Blueprint:
    """The run's view: tau_hat and k_hat (with the true values where the rig
    is simulated), d / r / y, the tracking error y - d, and the XY diagrams
    r-y, d-y and F-y (where the rig reports a ``force``); every view shows
    the last ``window_s`` seconds before the time cursor (None: the whole
    run)."""
    window = None if window_s is None else rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative())

    def series(origin, name, *entities):
        return rrb.TimeSeriesView(origin=origin, name=name, contents=[f"$origin/{e}" for e in entities],
                                  time_ranges=window, plot_legend=rrb.Corner2D.LeftTop)

    def xy(origin, name):
        return rrb.Spatial2DView(origin=origin, name=name, time_ranges=window)

    true = simulated
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                series("/tau", "tau_hat (ms)", "tau_hat", *(["tau_true"] if true else [])),
                series("/k", "k_hat (-)", "k_hat", *(["k_true"] if true else [])),
                series("/displacement", "d, r, y (mm)", "d", "r", "y"),
                series("/error", "tracking error y - d (mm)", "y_minus_d"),
            ),
            rrb.Vertical(
                xy("/xy/r_y", "r-y (mm): y against r"),
                xy("/xy/d_y", "d-y (mm): y against d"),
                *([xy("/xy/F_y", "F-y: F (kN) against y (mm)")] if force else []),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


def recording_name(preset: str | None, start_time: str | None, kind: str = "live") -> str:
    """``"<kind> <preset> <start time, UTC>"``, the name a run's recording
    shows: what it is comes first (``live``, ``replay x10``), because the
    viewer's recordings panel cuts long names at their end."""
    when = start_time or ""
    try:
        stamp = datetime.fromisoformat(when)
        if stamp.tzinfo is not None:
            stamp = stamp.astimezone(timezone.utc)
        when = stamp.strftime("%Y-%m-%d %H:%M:%S UTC")
    except ValueError:
        pass
    return f"{kind} {preset or 'custom'} {when}".strip()


# --------------------------------------------------------------------------
# Sending

# rerun-sdk 0.41 takes its list of streams while holding the GIL when it
# creates one (new_recording, new_blueprint), and holds that list, without the
# GIL, while flush_and_cleanup_orphaned_recordings waits for every stream to
# flush -- whose last step, dropping an Arrow buffer over numpy data, needs the
# GIL: a stream created while another is cleaned up deadlocks the process
# (seen with 6 threads opening and closing streams).  Both go under this lock,
# which a thread waits for without holding the GIL.
_SDK = threading.Lock()


def _open(recording_id: str, name: str, simulated: bool, force: bool, grpc_url: str | None,
          save_path: str | Path | None, window_s: float | None) -> rr.RecordingStream:
    with _SDK:
        stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
        view = blueprint(simulated, window_s, force)
        if save_path is not None:
            stream.save(save_path)
            stream.send_blueprint(view, make_active=True, make_default=True)
        else:
            url = grpc_url or DEFAULT_GRPC_URL
            stream.connect_grpc(url)
            # not stream.send_blueprint: in rerun-sdk 0.41 it builds the blueprint in
            # an in-memory stream that references itself and is never freed (two
            # threads for the life of the process, every run); a blueprint sent on
            # its own gRPC stream is released as soon as it is sent
            view.connect_grpc(APP_ID, url=url, make_active=True, make_default=True)
    stream.send_recording_name(name)
    for entity, (_col, _scale, label, colour) in _SERIES.items():
        if simulated or entity not in _TRUE:
            stream.log(entity, rr.SeriesLines(names=label, colors=[colour]), static=True)
    stream.log(_ERROR[0], rr.SeriesLines(names=_ERROR[1], colors=[_ERROR[2]]), static=True)
    for entity, (*_axes, colour) in _xy(force).items():
        # the 2D view draws y downwards: flip the points' frame so y is up
        stream.log(entity, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        stream.log(entity, rr.Points2D.from_fields(colors=[colour], radii=rr.Radius.ui_points(1.5)),
                   static=True)
    return stream


def _free_orphans() -> None:
    """Free the streams nobody references any more (see ``_close``)."""
    with _SDK:
        flush_and_cleanup_orphaned_recordings()


def _close(stream: rr.RecordingStream, timeout: float) -> None:
    """Flush (at most ``timeout`` s) and disconnect a stream.

    That alone does not free it: in rerun-sdk 0.41 a ``RecordingStream``
    whose last reference is dropped is only disconnected and kept, with its
    RecordingStream and ChunkBatcher threads, in a list of orphans until
    ``flush_and_cleanup_orphaned_recordings`` (which ``rr.init`` also
    calls) frees the orphans nobody references.  So the caller drops its
    last reference after this, then calls ``_free_orphans`` (see
    ``LiveLogger._run``)."""
    try:
        stream.flush(timeout_sec=timeout)
    finally:
        stream.disconnect()


def _xy(force: bool) -> dict:
    return {e: v for e, v in _XY.items() if force or e not in _FORCE}


def _send(stream: rr.RecordingStream, col, simulated: bool, force: bool) -> None:
    """One batch of rows as columns, in the units of ``_SERIES``;
    ``col(name)`` gives the array of a signal of ``_NAMES`` (SI)."""
    index = [rr.TimeColumn(TIMELINE, duration=col("t"))]
    for entity, (name, scale, _label, _colour) in _SERIES.items():
        if simulated or entity not in _TRUE:
            stream.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=col(name) * scale))
    stream.send_columns(_ERROR[0], indexes=index,
                        columns=rr.Scalars.columns(scalars=(col("y") - col("d")) * MM))
    for entity, (x, sx, y, sy, _colour) in _xy(force).items():
        xy = np.column_stack((col(x) * sx, col(y) * sy))
        stream.send_columns(entity, indexes=index, columns=rr.Points2D.columns(positions=xy))


class LiveLogger:
    """Streams a live run into Rerun: a consumer of the run's ``LiveTap``.

    A thread of its own opens the Rerun stream, reads the tap's new windows
    every ``batch_s`` seconds (its own cursor: the tap never waits on it)
    and sends them with ``send_columns``.  Once the tap is finished and
    read, it flushes, disconnects and frees its stream (``_close``), and the
    thread ends: nothing of a run stays behind in Rerun's SDK.  The caller
    never waits on Rerun; ``close()`` ends the logger early (the server
    shutting down) and waits for that.
    """

    def __init__(self, tap: LiveTap, run_id: str, name: str, grpc_url: str | None = None,
                 simulated: bool = True, save_path: str | Path | None = None, *, force: bool = True,
                 window_s: float | None = WINDOW_S, batch_s: float = 0.1, flush_timeout: float = 10.0):
        self.tap = tap
        self.run_id = run_id
        self.simulated = simulated
        self.force = force
        self.batch_s = batch_s
        self.flush_timeout = flush_timeout
        self.sent = 0
        self.error: BaseException | None = None
        self._cursor = -1
        self._wake = threading.Event()
        self._closing = False
        self._stream: rr.RecordingStream | None = None
        self._thread = threading.Thread(target=self._run, args=(name, grpc_url, save_path, window_s),
                                        name=f"eadc-rerun-{run_id}", daemon=True)
        self._thread.start()

    @property
    def done(self) -> bool:
        """The run is sent (or logging stopped) and the stream is freed."""
        return not self._thread.is_alive()

    def _run(self, name, grpc_url, save_path, window_s) -> None:
        try:
            self._stream = _open(self.run_id, name, self.simulated, self.force, grpc_url, save_path, window_s)
        except Exception as exc:  # the run goes on without its live view
            self.error = exc
            log.warning("run %s: no live Rerun view (%s)", self.run_id, exc)
            _free_orphans()
            return
        try:
            while True:
                finished = self.tap.finished   # read first: once finished, every window is in the tap
                while self._send_new():
                    pass
                if finished or self._closing or self.error is not None:
                    return
                self._wake.wait(self.batch_s)
        finally:
            try:
                _close(self._stream, self.flush_timeout)
            except Exception as exc:  # logging must never take the server down
                log.warning("run %s: closing its Rerun stream: %s", self.run_id, exc)
            finally:
                self._stream = None      # the last reference: the stream is an orphan now
                _free_orphans()

    def _send_new(self) -> bool:
        """Send the tap's windows after the cursor; True if there may be more."""
        w = self.tap.since(self._cursor, limit=_BATCH)
        if len(w) == 0:
            return False
        try:
            _send(self._stream, w.column, self.simulated, self.force)
        except Exception as exc:  # logging must never take the server down
            self.error = exc
            log.warning("Rerun logging of run %s stopped: %s", self.run_id, exc)
            return False
        self.sent += len(w)
        self._cursor = int(w.k[-1])
        return len(w) == _BATCH

    def close(self, timeout: float = 15.0) -> None:
        """Stop following the tap, send what it holds, free the stream."""
        self._closing = True
        self._wake.set()
        self._thread.join(timeout)

    def join(self, timeout: float | None = None) -> None:
        """Wait until the finished run is sent and the stream freed."""
        self._thread.join(timeout)

    def __enter__(self) -> "LiveLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------
# Replay

def _check_viewer(url: str) -> None:
    """Fail early, in words, when nothing listens at the gRPC URL."""
    parts = urlsplit(url)
    if not parts.scheme.startswith("rerun") or parts.port is None and parts.hostname is None:
        raise ReplayError(f"{url}: not a Rerun gRPC URL (e.g. {DEFAULT_GRPC_URL})")
    host = parts.hostname or "127.0.0.1"
    port = parts.port or (443 if parts.scheme.endswith("https") else 80)
    try:
        with socket.create_connection((host, port), timeout=2.0):
            pass
    except OSError as exc:
        raise ReplayError(f"no Rerun viewer answers at {url} ({exc.strerror or exc}): start one "
                          "with `eadc serve` (or `rerun --serve-web`), or write a file with "
                          "--save FILE.rrd") from None


def replay(path, speed=1, connect: str | None = None, save: str | Path | None = None,
           rate_hz: float = 500.0, *, window_s: float | None = WINDOW_S, batch_s: float = 0.1,
           stop: threading.Event | None = None) -> str:
    """Stream the recording at ``path`` into Rerun as a new recording.

    ``speed``: 1 = real time, 10 = ten times faster, "max" = as fast as
    possible.  ``connect``: a viewer's gRPC URL (default ``DEFAULT_GRPC_URL``);
    ``save``: an .rrd file instead.  The MCAP file is only read.  Returns the
    new recording id, ``"<run_id>-replay-<stamp>"``.  ``stop``: once set,
    the replay ends at its next batch, what was sent kept (the server's
    ``POST /api/replays/{id}/stop``).

    Raises
    ------
    engine.recording.RecordingError
        The file is not a readable eadc-lab recording.
    ReplayError
        Bad speed, both ``connect`` and ``save``, or no viewer at ``connect``.
    """
    from engine.recording import load_every, summary

    factor = _speed(speed)
    if connect is not None and save is not None:
        raise ReplayError("replay goes to a viewer (connect) or to a file (save), not both")
    if save is None:
        connect = connect or DEFAULT_GRPC_URL
        _check_viewer(connect)
    # the steps the live view showed, read chunk by chunk: a replay of any length takes little memory
    rec = load_every(path, _every(summary(path, verify=False)["config"].get("dt"), rate_hz))
    n = len(rec.signals.get("t", ()))
    rows = np.column_stack([rec.signals.get(name, np.full(n, np.nan)) for name in _NAMES]) if n \
        else np.empty((0, len(_NAMES)))
    simulated = is_simulated(rec.config.get("rig") or {})   # the engine's answer for the recorded rig
    force = reports_force(rec.config.get("rig") or {})
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    recording_id = f"{rec.run_id}-replay-{stamp}-{secrets.token_hex(2)}"
    label = "max" if math.isinf(factor) else f"x{factor:g}"
    name = recording_name(rec.info.get("preset"), rec.info.get("start_time"), kind=f"replay {label}")
    stream = _open(recording_id, name, simulated, force, connect, save, window_s)
    try:
        t = rows[:, _I["t"]]
        if math.isinf(factor):
            for i in range(0, len(rows), 50_000):
                if stop is not None and stop.is_set():
                    break
                _send(stream, _columns(rows[i:i + 50_000]), simulated, force)
        elif len(rows):     # every batch_s, what is due by then at ``factor`` x real time
            t0, wall0, done = t[0], time.monotonic(), 0
            while done < len(rows) and not (stop is not None and stop.is_set()):
                due = t0 + (time.monotonic() - wall0) * factor
                upto = int(np.searchsorted(t, due, side="right"))
                if upto > done:
                    _send(stream, _columns(rows[done:upto]), simulated, force)
                    done = upto
                if done < len(rows):
                    if stop is not None:
                        stop.wait(batch_s)
                    else:
                        time.sleep(batch_s)
    finally:
        try:
            _close(stream, 30.0)
        finally:
            del stream       # the last reference (see _close)
            _free_orphans()
    return recording_id


def _every(dt: float | None, rate_hz: float) -> int:
    """The window length of the live tap for ``rate_hz``: a replay shows
    what the live view showed (the first row of every window)."""
    if not rate_hz > 0:
        raise ReplayError(f"rate {rate_hz!r}: a positive rate in Hz, e.g. 500")
    return max(1, int(round(1.0 / ((dt or 1e-3) * rate_hz))))


def _columns(rows: np.ndarray):
    """``col(name)`` over rows whose columns are ``_NAMES``."""
    return lambda name: rows[:, _I[name]]
