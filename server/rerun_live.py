"""A live run in Rerun: ``LiveLogger``, a consumer of the run's
``server.tap.LiveTap`` (the display resolution, the same windows the
WebSocket stream gets), sending them in columns, in batches, on its own
thread (the run never waits on it)."""
from __future__ import annotations

import logging
import threading
from pathlib import Path

import rerun as rr

from .rerun_blueprint import WINDOW_S
from .rerun_stream import close_stream, free_orphans, open_stream, send
from .tap import LiveTap

__all__ = ["LiveLogger"]

log = logging.getLogger(__name__)
_BATCH = 5000     # windows per send_columns call


class LiveLogger:
    """Streams a live run into Rerun: a consumer of the run's ``LiveTap``.

    A thread of its own opens the Rerun stream, reads the tap's new windows
    every ``batch_s`` seconds (its own cursor: the tap never waits on it)
    and sends them with ``send_columns``.  Once the tap is finished and
    read, it flushes, disconnects and frees its stream (``server.rerun_stream.close_stream``), and the
    thread ends: nothing of a run stays behind in Rerun's SDK.  The caller
    never waits on Rerun; ``close()`` ends the logger early (the server
    shutting down) and waits for that.
    """

    def __init__(self, tap: LiveTap, run_id: str, name: str, grpc_url: str | None = None,
                 simulated: bool = True, save_path: str | Path | None = None, *, force: bool = True,
                 opensees: bool = False, actuators: int = 1,
                 window_s: float | None = WINDOW_S, batch_s: float = 0.1, flush_timeout: float = 10.0):
        self.tap = tap
        self.run_id = run_id
        self.simulated = simulated
        self.force = force
        self.opensees = opensees     # an OpenSees run: its target too
        self.actuators = actuators   # two: the second's and the DOFs' (a tap of as many)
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
            self._stream = open_stream(self.run_id, name, self.simulated, self.force, grpc_url, save_path, window_s,
                                       opensees=self.opensees, actuators=self.actuators)
        except Exception as exc:  # the run goes on without its live view
            self.error = exc
            log.warning("run %s: no live Rerun view (%s)", self.run_id, exc)
            free_orphans()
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
                close_stream(self._stream, self.flush_timeout)
            except Exception as exc:  # logging must never take the server down
                log.warning("run %s: closing its Rerun stream: %s", self.run_id, exc)
            finally:
                self._stream = None      # the last reference: the stream is an orphan now
                free_orphans()

    def _send_new(self) -> bool:
        """Send the tap's windows after the cursor; True if there may be more."""
        w = self.tap.since(self._cursor, limit=_BATCH)
        if len(w) == 0:
            return False
        try:
            send(self._stream, w.column, self.simulated, self.force, self.opensees, self.actuators)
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
