"""The Rerun viewer the server hosts (``server.viewer.Viewer``), the live
logging of runs into it and the replays of recordings.

Each live run gets one ``server.rerun_live.LiveLogger``: a consumer of the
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
from urllib.parse import quote

from ..errors import InvalidConfig, NotFound, TooManyRequests, Unavailable
from ..guard import host_names
from ..replay import replay
from ..rerun_blueprint import recording_name
from ..rerun_live import LiveLogger
from ..settings import Settings
from ..tap import LiveTap
from ..viewer import Viewer, url_host
from .recordings import RecordingService

log = logging.getLogger("eadc.server")

KEPT_REPLAYS = 1000   # finished replays listed (every running one is, and at most --max-replays run)


def viewer_origins(settings: Settings) -> tuple[str, ...]:
    """The origins of the web viewer's page (``/viewer/`` of this server,
    ``server.rerun_web``) under every name this server answers to
    (``server.guard.host_names``), which its gRPC server must let read it;
    ``--allowed-host '*'``: this server's port on any host."""
    names = host_names(settings)
    port = settings.port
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
        self._replays: OrderedDict[str, dict] = OrderedDict()     # replay id -> entry, oldest first
        self._stops: dict[str, threading.Event] = {}              # replay id -> its stop, while it runs
        self._threads: dict[str, threading.Thread] = {}

    def start(self) -> None:
        """Start the viewer child, where ``Settings.viewer`` asks for it.
        Raises ``server.viewer.ViewerError`` (e.g. a taken port)."""
        if self.settings.viewer and self.viewer is None:
            self.viewer = Viewer(self.settings.host, self.settings.grpc_port, self.settings.web_port,
                                 cors_origins=viewer_origins(self.settings)).start()

    def close(self) -> None:
        """Stop the replays, send what the live loggers hold, free their
        streams, stop the viewer."""
        self.close_replays()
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
        checked against the names this server answers to): the viewer's
        page is this server's ``/viewer/`` and its gRPC server listens on the
        same address as the API, so a browser on another machine reaches
        both by that name, and so must the gRPC address inside the page's
        ``?url=``.  None: the server's own view (a loopback name for
        0.0.0.0).  ``web_url`` is the page of ``server.rerun_web``, which
        asks nothing of the internet (not Rerun's own page on
        ``--web-port``, which does: Google Fonts, analytics)."""
        v = self.viewer
        if v is None:
            return None
        name = url_host(host) if host else url_host(self.settings.host)
        grpc_url = f"rerun+http://{name}:{self.settings.grpc_port}/proxy"
        return {"web_url": f"http://{name}:{self.settings.port}/viewer/?url={quote(grpc_url, safe='')}",
                "grpc_url": grpc_url,
                "web_port": self.settings.web_port, "grpc_port": self.settings.grpc_port}

    def grpc_origin(self, host: str | None) -> str:
        """``http://NAME:GRPC``: where the viewer's page connects (its CSP)."""
        name = url_host(host) if host else url_host(self.settings.host)
        return f"http://{name}:{self.settings.grpc_port}"

    # --- live ----------------------------------------------------------------
    def follow(self, run_id: str, preset: str | None, simulated: bool, force: bool, tap: LiveTap,
               opensees: bool = False, actuators: int = 1) -> None:
        """Log a live run into the viewer from its tap, in the logger's own
        thread: the caller never waits on Rerun (no viewer: nothing; a
        logger that cannot start: a warning, the run goes on).  ``force``: the
        rig reports a specimen force (else no F-y panel); ``opensees``: an
        OpenSees run (its target panel); ``actuators``: two, the second's and
        the DOFs' panels."""
        if self.viewer is None:
            return
        name = recording_name(preset, datetime.now(timezone.utc).isoformat())
        logger = LiveLogger(tap, run_id, name, self.viewer.grpc_url, simulated=simulated, force=force,
                            opensees=opensees, actuators=actuators)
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
        entry.  Bounded: at most ``--max-replays`` at once
        (``TooManyRequests`` above), none slower than ``--min-replay-speed``
        (``InvalidConfig``)."""
        if self.viewer is None:
            path = self.recordings.path(rec_id)
            raise Unavailable("the Rerun viewer is not running on this server (started with --no-viewer): "
                              f"replay from the command line with `eadc replay {path}` instead")
        slowest = self.settings.min_replay_speed
        if not fastest and speed < slowest:
            raise InvalidConfig([{"key": "speed", "value": speed, "message":
                                  f"a replay runs at {slowest:g} times real time or faster on this server (eadc "
                                  f"serve --min-replay-speed): give speed >= {slowest:g}, or fastest"}])
        path = self.recordings.readable(rec_id, "replayed")
        replay_id = f"{rec_id}-replay-{secrets.token_hex(3)}"
        entry = {"replay_id": replay_id, "recording_id": rec_id,
                 "speed": float(speed), "fastest": fastest, "display_rate": self.settings.display_rate,
                 "state": "replaying", "rerun_recording_id": None, "error": None,
                 "warning": self.recordings.warning(rec_id)}
        grpc_url = self.viewer.grpc_url
        stop = threading.Event()

        def work():
            try:
                rerun_id = replay(path, "max" if fastest else speed, connect=grpc_url,
                                  rate_hz=entry["display_rate"], stop=stop)
                entry["rerun_recording_id"] = str(rerun_id)
                entry["state"] = "stopped" if stop.is_set() else "done"
            except Exception as exc:
                entry["state"], entry["error"] = "failed", f"{type(exc).__name__}: {exc}"
                log.warning("replay of %s failed: %s", rec_id, exc)
            finally:
                with self._lock:
                    self._stops.pop(replay_id, None)
                    self._threads.pop(replay_id, None)

        thread = threading.Thread(target=work, name=f"eadc-replay-{rec_id}", daemon=True)
        with self._lock:
            running = [r for r in self._replays.values() if r["state"] == "replaying"]
            most = self.settings.max_replays
            if len(running) >= most:
                raise TooManyRequests(
                    f"{len(running)} replays run already, the most this server runs at once (eadc serve "
                    f"--max-replays {most}): wait until one ends, or stop one with POST /api/replays/"
                    f"{running[0]['replay_id']}/stop (GET /api/replays lists them)")
            self._replays[replay_id] = entry
            self._stops[replay_id] = stop
            self._threads[replay_id] = thread
            finished = [k for k, r in self._replays.items() if r["state"] != "replaying"]
            for k in finished[:max(0, len(finished) - KEPT_REPLAYS)]:
                del self._replays[k]
        thread.start()
        return entry

    def stop_replay(self, replay_id: str, wait: float = 10.0) -> dict:
        """End a replay at its next batch (what was sent stays in the viewer)
        and wait for its thread (at most ``wait`` s); idempotent."""
        with self._lock:
            entry = self._replays.get(replay_id)
            stop, thread = self._stops.get(replay_id), self._threads.get(replay_id)
        if entry is None:
            raise NotFound(f"no replay {replay_id[:80]!r} on this server (GET /api/replays lists them)")
        if stop is not None:
            stop.set()
            thread.join(wait)
        return dict(entry)

    def all_replays(self) -> list[dict]:
        """Every replay of this server: those running and the last
        ``KEPT_REPLAYS`` finished ones, newest first."""
        with self._lock:
            return [dict(r) for r in reversed(self._replays.values())]

    def replays(self, rec_id: str) -> list[dict]:
        """The replays of one recording, newest first."""
        with self._lock:
            return [dict(r) for r in reversed(self._replays.values()) if r["recording_id"] == rec_id]

    def forget(self, rec_id: str) -> None:
        """A deleted recording: its finished replays go too (a running one
        stays listed until it ends, and counts against --max-replays)."""
        with self._lock:
            for k in [k for k, r in self._replays.items() if r["recording_id"] == rec_id and r["state"] != "replaying"]:
                del self._replays[k]

    def close_replays(self, wait: float = 10.0) -> None:
        """Stop every replay and wait for their threads."""
        with self._lock:
            stops, threads = list(self._stops.values()), list(self._threads.values())
        for stop in stops:
            stop.set()
        for thread in threads:
            thread.join(wait)
