"""A run in Rerun: the blueprint, live logging and the replay of recordings.

One Rerun recording per run (application ``eadc-lab``, recording id = run id,
name = preset and start time), on a duration timeline ``t`` (simulated time,
s).  Signals go in columns (``send_columns``), in batches, decimated to a
configurable rate; the MCAP recording keeps every step.

Entities (time series in SI units; the XY diagrams in mm and kN, as the
report's figures)::

    tau/tau_hat, tau/tau_true      s
    k/k_hat, k/k_true              -
    displacement/d, /r, /y         m
    error/y_minus_d                m
    xy/r_y/points                  (r, y) mm
    xy/d_y/points                  (d, y) mm
    xy/F_y/points                  (y mm, F kN)
"""
from __future__ import annotations

import argparse
import logging
import math
import secrets
import socket
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from engine.telemetry import COL

__all__ = ["APP_ID", "DEFAULT_GRPC_URL", "LiveLogger", "ReplayError", "add_replay_parser",
           "blueprint", "cmd_replay", "recording_name", "replay"]

APP_ID = "eadc-lab"
DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"
TIMELINE = "t"
log = logging.getLogger(__name__)
WINDOW_S = 10.0          # the scrolling window of a live view, s of simulated time

# the telemetry columns the view needs, in this order in the buffers below
_NAMES = ("t", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true", "stability_margin")
_SRC = [COL[name] for name in _NAMES]
_I = {name: i for i, name in enumerate(_NAMES)}

# entity -> (column, legend name, colour); the true values only where simulated
_SERIES = {
    "tau/tau_hat": ("tau_hat", "tau_hat", (230, 80, 60)),
    "tau/tau_true": ("tau_true", "tau (true)", (160, 160, 160)),
    "k/k_hat": ("k_hat", "k_hat", (60, 140, 230)),
    "k/k_true": ("k_true", "k (true)", (160, 160, 160)),
    "displacement/d": ("d", "d desired", (120, 200, 90)),
    "displacement/r": ("r", "r command", (240, 180, 50)),
    "displacement/y": ("y", "y measured", (60, 140, 230)),
    "stability/margin": ("stability_margin", "margin (above 1 stable)", (200, 60, 60)),
}
_TRUE = ("tau/tau_true", "k/k_true")
_ERROR = ("error/y_minus_d", "y - d", (210, 70, 170))
# entity -> (x column, x scale, y column, y scale, colour)
_XY = {
    "xy/r_y/points": ("r", 1e3, "y", 1e3, (240, 180, 50)),
    "xy/d_y/points": ("d", 1e3, "y", 1e3, (120, 200, 90)),
    "xy/F_y/points": ("y", 1e3, "F", 1e-3, (200, 120, 220)),
}


class ReplayError(RuntimeError):
    """A replay cannot go where it was asked to (no viewer there, bad speed)."""


def blueprint(simulated: bool, window_s: float | None = WINDOW_S) -> rrb.Blueprint:
    """The run's view: tau_hat and k_hat (with the true values where the rig
    is simulated), d / r / y, the tracking error y - d, the live stability
    margin (RTHS runs), and the XY diagrams
    r-y, d-y and F-y; every view shows the last ``window_s`` seconds before
    the time cursor (None: the whole run)."""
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
                series("/tau", "tau_hat (s)", "tau_hat", *(["tau_true"] if true else [])),
                series("/k", "k_hat", "k_hat", *(["k_true"] if true else [])),
                series("/displacement", "d, r, y (m)", "d", "r", "y"),
                series("/error", "tracking error y - d (m)", "y_minus_d"),
                series("/stability", "stability margin (RTHS)", "margin"),
            ),
            rrb.Vertical(
                xy("/xy/r_y", "r-y (mm): y against r"),
                xy("/xy/d_y", "d-y (mm): y against d"),
                xy("/xy/F_y", "F-y: F (kN) against y (mm)"),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


def recording_name(preset: str | None, start_time: str | None) -> str:
    """``"<preset> <start time, UTC>"``, the name a run's recording shows."""
    when = start_time or ""
    try:
        stamp = datetime.fromisoformat(when)
        if stamp.tzinfo is not None:
            stamp = stamp.astimezone(timezone.utc)
        when = stamp.strftime("%Y-%m-%d %H:%M:%S UTC")
    except ValueError:
        pass
    return f"{preset or 'custom'} {when}".strip()


# --------------------------------------------------------------------------
# Sending

def _open(recording_id: str, name: str, simulated: bool, grpc_url: str | None,
          save_path: str | Path | None, window_s: float | None) -> rr.RecordingStream:
    stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
    view = blueprint(simulated, window_s)
    if save_path is not None:
        stream.save(save_path)
    else:
        stream.connect_grpc(grpc_url or DEFAULT_GRPC_URL)
    stream.send_blueprint(view, make_active=True, make_default=True)
    stream.send_recording_name(name)
    for entity, (_col, label, colour) in _SERIES.items():
        if simulated or entity not in _TRUE:
            stream.log(entity, rr.SeriesLines(names=label, colors=[colour]), static=True)
    stream.log(_ERROR[0], rr.SeriesLines(names=_ERROR[1], colors=[_ERROR[2]]), static=True)
    for entity, (*_axes, colour) in _XY.items():
        # the 2D view draws y downwards: flip the points' frame so y is up
        stream.log(entity, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        stream.log(entity, rr.Points2D.from_fields(colors=[colour], radii=rr.Radius.ui_points(1.5)),
                   static=True)
    return stream


def _send(stream: rr.RecordingStream, block: np.ndarray, simulated: bool) -> None:
    """One batch of decimated rows (columns ``_NAMES``) as columns."""
    index = [rr.TimeColumn(TIMELINE, duration=block[:, _I["t"]])]
    for entity, (col, _label, _colour) in _SERIES.items():
        if simulated or entity not in _TRUE:
            values = block[:, _I[col]]   # an infinite margin (stable whatever the delay) is left out
            stream.send_columns(entity, indexes=index,
                                columns=rr.Scalars.columns(scalars=np.where(np.isinf(values), np.nan, values)))
    stream.send_columns(_ERROR[0], indexes=index,
                        columns=rr.Scalars.columns(scalars=block[:, _I["y"]] - block[:, _I["d"]]))
    for entity, (x, sx, y, sy, _colour) in _XY.items():
        xy = np.column_stack((block[:, _I[x]] * sx, block[:, _I[y]] * sy))
        stream.send_columns(entity, indexes=index, columns=rr.Points2D.columns(positions=xy))


class _Decimator:
    """Keeps the first row of every 1/rate_hz slot of simulated time, across
    blocks: a run of n steps of dt gives ceil(n dt rate_hz) rows, or n if
    the rate exceeds the step rate."""

    def __init__(self, rate_hz: float):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz = {rate_hz}: the Rerun rate must be positive (Hz)")
        self.rate_hz = float(rate_hz)
        self._last = -math.inf

    def __call__(self, t: np.ndarray) -> np.ndarray:
        slot = np.floor(t * self.rate_hz + 1e-6)
        keep = np.empty(len(t), dtype=bool)
        if len(t):
            keep[0] = slot[0] > self._last
            keep[1:] = slot[1:] > slot[:-1]
            self._last = slot[-1]
        return keep


class _Ring:
    """A bounded buffer of rows; pushing into a full one drops the oldest."""

    def __init__(self, capacity: int, width: int):
        self._data = np.empty((capacity, width))
        self._start = 0
        self._count = 0
        self.dropped = 0
        self._lock = threading.Lock()

    def push(self, rows: np.ndarray) -> None:
        cap = len(self._data)
        with self._lock:
            n = len(rows)
            if n > cap:
                self.dropped += n - cap
                rows, n = rows[-cap:], cap
            over = self._count + n - cap
            if over > 0:
                self._start = (self._start + over) % cap
                self._count -= over
                self.dropped += over
            self._data[(self._start + self._count + np.arange(n)) % cap] = rows
            self._count += n

    def take(self) -> np.ndarray:
        with self._lock:
            out = self._data[(self._start + np.arange(self._count)) % len(self._data)]
            self._start = self._count = 0
        return out


class LiveLogger:
    """Streams a live run into Rerun: ``run.subscribe(logger.listener)``.

    ``listener(rows)`` never blocks: it decimates the block to ``rate_hz``
    and appends it to a bounded buffer (``buffer_s`` seconds of decimated
    samples; when the sender falls behind the oldest are dropped and counted
    in ``dropped``).  A background thread sends what the buffer holds every
    ``batch_s`` seconds with ``send_columns``.  ``close()`` sends the rest,
    flushes and disconnects.
    """

    def __init__(self, run_id: str, name: str, grpc_url: str | None = None, simulated: bool = True,
                 rate_hz: float = 500.0, save_path: str | Path | None = None, *,
                 window_s: float | None = WINDOW_S, buffer_s: float = 60.0, batch_s: float = 0.1):
        self.run_id = run_id
        self.simulated = simulated
        self.rate_hz = float(rate_hz)
        self.batch_s = batch_s
        self._decimate = _Decimator(rate_hz)
        self._buffer = _Ring(max(1024, int(buffer_s * rate_hz)), len(_NAMES))
        self.sent = 0
        self.error: BaseException | None = None
        self._stream = _open(run_id, name, simulated, grpc_url, save_path, window_s)
        self._wake = threading.Event()
        self._closing = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"eadc-rerun-{run_id}", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Decimated samples dropped because the sender fell behind."""
        return self._buffer.dropped

    def listener(self, rows: np.ndarray) -> None:
        """Take a block of telemetry rows (columns ``engine.telemetry.FIELDS``)."""
        if self._closing or len(rows) == 0:
            return
        rows = np.asarray(rows)
        kept = rows[self._decimate(rows[:, COL["t"]])]
        if len(kept):
            self._buffer.push(kept[:, _SRC])

    def _run(self) -> None:
        while not self._closing:
            self._wake.wait(self.batch_s)
            self._flush_buffer()

    def _flush_buffer(self) -> None:
        block = self._buffer.take()
        if len(block) == 0 or self.error is not None:
            return
        try:
            _send(self._stream, block, self.simulated)
            self.sent += len(block)
        except Exception as exc:  # logging must never take the server down
            self.error = exc
            log.warning("Rerun logging of run %s stopped: %s", self.run_id, exc)

    def close(self, timeout: float = 10.0) -> None:
        """Send what is buffered, flush (at most ``timeout`` s) and disconnect."""
        if self._closed:
            return
        self._closing = True
        self._wake.set()
        self._thread.join()
        self._flush_buffer()
        self._closed = True
        try:
            self._stream.flush(timeout_sec=timeout)
        finally:
            self._stream.disconnect()

    def __enter__(self) -> "LiveLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------
# Replay

def _speed(value) -> float:
    """1, 10 (any positive factor) or "max" (math.inf)."""
    if isinstance(value, str):
        if value.strip().lower() == "max":
            return math.inf
        try:
            value = float(value)
        except ValueError:
            raise ReplayError(f"speed {value!r}: use 1 (real time), 10 (10x faster) or max") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ReplayError(f"speed {value!r}: use 1 (real time), 10 (10x faster) or max")
    return float(value)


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
           rate_hz: float = 500.0, *, window_s: float | None = WINDOW_S, batch_s: float = 0.1) -> str:
    """Stream the recording at ``path`` into Rerun as a new recording.

    ``speed``: 1 = real time, 10 = ten times faster, "max" = as fast as
    possible.  ``connect``: a viewer's gRPC URL (default ``DEFAULT_GRPC_URL``);
    ``save``: an .rrd file instead.  The MCAP file is only read.  Returns the
    new recording id, ``"<run_id>-replay-<stamp>"``.

    Raises
    ------
    engine.recording.RecordingError
        The file is not a readable eadc-lab recording.
    ReplayError
        Bad speed, both ``connect`` and ``save``, or no viewer at ``connect``.
    """
    from engine.recording import load

    factor = _speed(speed)
    if connect is not None and save is not None:
        raise ReplayError("replay goes to a viewer (connect) or to a file (save), not both")
    if save is None:
        connect = connect or DEFAULT_GRPC_URL
        _check_viewer(connect)
    rec = load(path)
    n = rec.n_steps
    rows = np.column_stack([np.asarray(rec.signals[name], dtype=float) if name in rec.signals
                            else np.full(n, np.nan) for name in _NAMES]) if n else np.empty((0, len(_NAMES)))
    simulated = bool(np.isfinite(rows[:, _I["tau_true"]]).any()) if n else False
    rows = rows[_Decimator(rate_hz)(rows[:, _I["t"]])]
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    recording_id = f"{rec.run_id}-replay-{stamp}-{secrets.token_hex(2)}"
    label = "max" if math.isinf(factor) else f"x{factor:g}"
    name = f"{recording_name(rec.info.get('preset'), rec.info.get('start_time'))} (replay {label})"
    stream = _open(recording_id, name, simulated, connect, save, window_s)
    try:
        t = rows[:, _I["t"]]
        if math.isinf(factor):
            for i in range(0, len(rows), 50_000):
                _send(stream, rows[i:i + 50_000], simulated)
        elif len(rows):     # every batch_s, what is due by then at ``factor`` x real time
            t0, wall0, done = t[0], time.monotonic(), 0
            while done < len(rows):
                due = t0 + (time.monotonic() - wall0) * factor
                upto = int(np.searchsorted(t, due, side="right"))
                if upto > done:
                    _send(stream, rows[done:upto], simulated)
                    done = upto
                if done < len(rows):
                    time.sleep(batch_s)
        stream.flush(timeout_sec=30.0)
    finally:
        stream.disconnect()
    return recording_id


def cmd_replay(args) -> int:
    """``eadc replay FILE.mcap [--speed 1|10|max] [--connect URL | --save FILE.rrd] [--rate HZ]``"""
    from engine.recording import RecordingError

    try:
        rid = replay(args.recording, speed=args.speed, connect=args.connect, save=args.save,
                     rate_hz=args.rate)
    except FileNotFoundError as exc:
        print(f"eadc: {args.recording}: no such file ({exc.strerror})", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"eadc: {exc.filename or args.recording}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except (RecordingError, ReplayError, ValueError) as exc:
        print(f"eadc: {exc}", file=sys.stderr)
        return 1
    where = args.save or args.connect or DEFAULT_GRPC_URL
    print(f"replayed {args.recording} as Rerun recording {rid} to {where}")
    return 0


def _speed_arg(text: str):
    try:
        value = _speed(text)
    except ReplayError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return "max" if math.isinf(value) else value


def _rate_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0:
        raise argparse.ArgumentTypeError(f"--rate {text!r}: a positive rate in Hz, e.g. 500")
    return value


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``eadc replay`` to an argparse subparsers object (``func=cmd_replay``)."""
    p = subparsers.add_parser(
        "replay", help="stream a recorded run into the Rerun viewer (or an .rrd file)",
        description="Stream a recorded run (MCAP) into Rerun as a new recording, with the run's "
                    "blueprint. The file is only read.")
    p.add_argument("recording", metavar="FILE.mcap", help="a recording written by eadc run / eadc serve")
    p.add_argument("--speed", type=_speed_arg, default=1.0, metavar="1|10|max",
                   help="1 = real time (default), 10 = ten times faster, max = as fast as possible")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--connect", metavar="URL",
                       help=f"the viewer's gRPC URL (default {DEFAULT_GRPC_URL}, the one eadc serve starts)")
    where.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file instead of streaming to a viewer")
    p.add_argument("--rate", type=_rate_arg, default=500.0, metavar="HZ",
                   help="samples per second of simulated time sent to Rerun (default 500)")
    p.set_defaults(func=cmd_replay)
    return p
