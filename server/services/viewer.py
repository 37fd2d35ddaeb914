"""The Rerun viewer the server hosts (``server.viewer.Viewer``), the live
logging of runs into it and the replays of recordings.

Each live run gets one ``server.rerun_log.LiveLogger``: a consumer of the
run's tap with a thread of its own, which frees its Rerun stream once the
run is sent.  Finished loggers are dropped from the table at the next
start, so nothing of a run stays here.
"""
from __future__ import annotations

import logging
import secrets
import threading
from collections import OrderedDict
from datetime import datetime, timezone

from ..errors import Unavailable
from ..guard import host_names
from ..rerun_log import LiveLogger, recording_name, replay
from ..settings import Settings
from ..tap import LiveTap
from ..viewer import Viewer, web_viewer_url
from .recordings import RecordingService

log = logging.getLogger("eadc.server")

_REPLAYS_PER_RECORDING = 10
_RECORDINGS_WITH_REPLAYS = 100


def viewer_origins(settings: Settings) -> tuple[str, ...]:
    """The origins of the web viewer's page under every name this server
    answers to (``server.guard.host_names``), which its gRPC server must
    let read it; ``--allowed-host '*'``: the web viewer's port on any host."""
    names = host_names(settings)
    port = settings.web_port
    if names is None:
        return (f"http://*:{port}",)
    return tuple(sorted(f"http://[{n}]:{port}" if ":" in n else f"http://{n}:{port}" for n in names))


class ViewerService:
    def __init__(self, settings: Settings, recordings: RecordingService):
        self.settings = settings
        self.recordings = recordings
        self.viewer: Viewer | None = None
        self._lock = threading.Lock()
        self._loggers: list[LiveLogger] = []
        self._replays: OrderedDict[str, list[dict]] = OrderedDict()

    def start(self) -> None:
        """Start the viewer child, where ``Settings.viewer`` asks for it.
        Raises ``server.viewer.ViewerError`` (e.g. a taken port)."""
        if self.settings.viewer and self.viewer is None:
            self.viewer = Viewer(self.settings.host, self.settings.grpc_port, self.settings.web_port,
                                 cors_origins=viewer_origins(self.settings)).start()

    def close(self) -> None:
        """Send what the live loggers hold, free their streams, stop the viewer."""
        with self._lock:
            loggers, self._loggers = self._loggers, []
        for logger in loggers:
            logger.close()
        if self.viewer is not None:
            try:
                self.viewer.stop()
            finally:
                self.viewer = None

    def info(self, host: str | None = None) -> dict | None:
        """The viewer's URLs (None: no viewer).  ``host``: the name the
        client reached this server by (its Host header, which the guard has
        checked against the names this server answers to): the viewer
        listens on the same address as the API, so a browser on another
        machine reaches it by the same name, and so must the gRPC address
        inside the web viewer's ``?url=``.  None: the server's own view
        (``Viewer.grpc_url``, a loopback name for 0.0.0.0)."""
        v = self.viewer
        if v is None:
            return None
        grpc_url, web_url = v.grpc_url, v.web_url
        if host:
            name = f"[{host}]" if ":" in host else host
            grpc_url = f"rerun+http://{name}:{self.settings.grpc_port}/proxy"
            web_url = web_viewer_url(f"http://{name}:{self.settings.web_port}/", grpc_url)
        return {"web_url": web_url, "grpc_url": grpc_url,
                "web_port": self.settings.web_port, "grpc_port": self.settings.grpc_port}

    # --- live ----------------------------------------------------------------
    def follow(self, run_id: str, preset: str | None, simulated: bool, force: bool, tap: LiveTap) -> None:
        """Log a live run into the viewer from its tap, in the logger's own
        thread: the caller never waits on Rerun (no viewer: nothing; a
        logger that cannot start: a warning, the run goes on).  ``force``: the
        rig reports a specimen force (else no F-y panel)."""
        if self.viewer is None:
            return
        name = recording_name(preset, datetime.now(timezone.utc).isoformat())
        logger = LiveLogger(tap, run_id, name, self.viewer.grpc_url, simulated=simulated, force=force)
        with self._lock:
            self._loggers = [x for x in self._loggers if not x.done] + [logger]

    def live_loggers(self) -> int:
        """Loggers whose run is not sent yet (or whose stream is not freed)."""
        with self._lock:
            return sum(not x.done for x in self._loggers)

    # --- replays -------------------------------------------------------------
    def replay(self, rec_id: str, speed: float = 1.0, fastest: bool = False) -> dict:
        """Stream a recording into the viewer as a new Rerun recording, in a
        thread of its own, at ``speed`` times real time (or as fast as
        possible: ``fastest``); the file is only read.  Returns the replay's
        entry."""
        if self.viewer is None:
            path = self.recordings.path(rec_id)
            raise Unavailable("the Rerun viewer is not running on this server (started with --no-viewer): "
                              f"replay from the command line with `eadc replay {path}` instead")
        path = self.recordings.readable(rec_id, "replayed")
        entry = {"replay_id": f"{rec_id}-replay-{secrets.token_hex(3)}", "recording_id": rec_id,
                 "speed": float(speed), "fastest": fastest, "display_rate": self.settings.display_rate,
                 "state": "replaying", "rerun_recording_id": None, "error": None}
        grpc_url = self.viewer.grpc_url

        def work():
            try:
                entry["rerun_recording_id"] = str(replay(path, "max" if fastest else speed, connect=grpc_url,
                                                         rate_hz=entry["display_rate"]))
                entry["state"] = "done"
            except Exception as exc:
                entry["state"], entry["error"] = "failed", f"{type(exc).__name__}: {exc}"
                log.warning("replay of %s failed: %s", rec_id, exc)

        with self._lock:
            entries = self._replays.setdefault(rec_id, [])
            entries.append(entry)
            del entries[:-_REPLAYS_PER_RECORDING]
            self._replays.move_to_end(rec_id)
            while len(self._replays) > _RECORDINGS_WITH_REPLAYS:
                self._replays.popitem(last=False)
        threading.Thread(target=work, name=f"eadc-replay-{rec_id}", daemon=True).start()
        return entry

    def replays(self, rec_id: str) -> list[dict]:
        with self._lock:
            return [dict(r) for r in self._replays.get(rec_id, ())]

    def forget(self, rec_id: str) -> None:
        """A deleted recording: its replays go too."""
        with self._lock:
            self._replays.pop(rec_id, None)
