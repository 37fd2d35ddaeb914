"""A recording replayed into Rerun: ``replay`` streams an MCAP file's steps,
at the live view's resolution (the first row of each window of the live
tap), as a new Rerun recording with the run's blueprint, to a viewer or an
.rrd file.  The file is only read, chunk by chunk.  The ``eadc replay``
command that calls it is ``server.replay_cli``."""
from __future__ import annotations

import math
import secrets
import socket
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from engine.rigs import is_simulated, reports_force

from .replay_cli import DEFAULT_GRPC_URL, ReplayError
from .replay_cli import speed_factor as _speed
from .rerun_blueprint import WINDOW_S, recording_name
from .rerun_stream import close_stream, free_orphans, open_stream, send

__all__ = ["replay"]

# the signals the view needs, in this order in a replay's rows
_NAMES = ("t", "d", "r", "y", "F", "tau_hat", "k_hat", "tau_true", "k_true", "target",
          # two actuators (engine.telemetry.WIDE_FIELDS; NaN in a one-actuator recording, not sent)
          "d_2", "r_2", "y_2", "tau_hat_2", "k_hat_2", "X_target", "theta_target", "X", "theta")
_I = {name: i for i, name in enumerate(_NAMES)}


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
    stream = open_stream(recording_id, name, simulated, force, connect, save, window_s, opensees=rec.opensees,
                         actuators=rec.actuators)
    try:
        t = rows[:, _I["t"]]
        if math.isinf(factor):
            for i in range(0, len(rows), 50_000):
                if stop is not None and stop.is_set():
                    break
                send(stream, _columns(rows[i:i + 50_000]), simulated, force, rec.opensees, rec.actuators)
        elif len(rows):     # every batch_s, what is due by then at ``factor`` x real time
            t0, wall0, done = t[0], time.monotonic(), 0
            while done < len(rows) and not (stop is not None and stop.is_set()):
                due = t0 + (time.monotonic() - wall0) * factor
                upto = int(np.searchsorted(t, due, side="right"))
                if upto > done:
                    send(stream, _columns(rows[done:upto]), simulated, force, rec.opensees, rec.actuators)
                    done = upto
                if done < len(rows):
                    if stop is not None:
                        stop.wait(batch_s)
                    else:
                        time.sleep(batch_s)
    finally:
        try:
            close_stream(stream, 30.0)
        finally:
            del stream       # the last reference (see server.rerun_stream.close_stream)
            free_orphans()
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
