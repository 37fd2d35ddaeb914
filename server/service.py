"""The one object that owns the server's state: the rig (one run at a time),
the runs table, the recordings folder, the Rerun viewer and the live loggers.

Routers stay thin and call this; it knows nothing of HTTP and refuses with
``server.errors`` exceptions, which ``server.app`` turns into answers.

A run is ``engine.run.Run``: its ``execute()`` runs in a worker thread here
(the engine itself runs the compiled loop in a further thread without the
GIL, and drains its ring in ours).  Listeners on the run (the stream buffer,
the Rerun logger) only append to bounded buffers.
"""
from __future__ import annotations

import copy
import importlib
import importlib.util
import logging
import re
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from pydantic import ValidationError

from engine import __version__
from engine.config import ConfigError, RunConfig
from engine.presets import DESCRIPTIONS, PRESETS, build_config
from engine.recording import RecordingError, summary
from engine.jsonable import jsonable
from engine.run import FINAL_STATES, Run

from .errors import Conflict, InvalidConfig, NotFound, Unavailable, field_errors, refusal
from .settings import Settings
from .stream import SampleBuffer

log = logging.getLogger("eadc.server")

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
SIMULATED_RIGS = ("first-order", "servo-hydraulic", "benchmark")


def optional_module(name: str):
    """``name`` imported, or None where it is not installed (yet).  An error
    inside a module that exists is not hidden."""
    try:
        if importlib.util.find_spec(name) is None:
            return None
    except ModuleNotFoundError:
        return None
    return importlib.import_module(name)


def safe_state_s(cfg: RunConfig) -> float:
    """Wall time a stopped run may take to end: its safe state's hold and
    ramp in realtime (``engine.safety``), next to nothing in fast mode."""
    safety = getattr(cfg.rig, "safety", None)
    if cfg.mode != "realtime" or safety is None:
        return 0.0
    return safety.hold_time + safety.ramp_time


@dataclass
class RunEntry:
    """A run the server started, with what it needs around it."""

    run: Run
    buffer: SampleBuffer
    thread: threading.Thread | None = None
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


class RunService:
    def __init__(self, settings: Settings):
        self.settings = settings
        self.recordings = Path(settings.recordings).expanduser().resolve()
        self.viewer = None           # server.viewer.Viewer while running
        self.closing = False
        self._lock = threading.Lock()
        self._runs: OrderedDict[str, RunEntry] = OrderedDict()
        self._active: RunEntry | None = None
        self._summaries: dict[Path, tuple[tuple[int, int], dict]] = {}
        self._figures: OrderedDict[tuple, bytes] = OrderedDict()
        self._figure_lock = threading.Lock()
        self._rerun = None           # server.rerun_log, when the viewer runs
        self._replays: dict[str, list[dict]] = {}
        self._started = False

    # --- life --------------------------------------------------------------
    def start(self) -> None:
        """Create the recordings folder and start the viewer (idempotent).
        Raises whatever ``Viewer.start`` raises (e.g. a taken port)."""
        if self._started:
            return
        self.closing = False
        self.recordings.mkdir(parents=True, exist_ok=True)
        if self.settings.viewer:
            viewer_mod = optional_module("server.viewer")
            rerun_mod = optional_module("server.rerun_log")
            if viewer_mod is None or rerun_mod is None:
                log.warning("the Rerun viewer is not available (server.viewer / server.rerun_log "
                            "missing): serving without it")
            else:
                viewer = viewer_mod.Viewer(self.settings.host, self.settings.grpc_port, self.settings.web_port)
                viewer.start()
                self.viewer, self._rerun = viewer, rerun_mod
        self._started = True

    def close(self) -> None:
        """Stop the running test and wait for its safe state to complete and
        its recording to be finished; then stop the viewer."""
        self.closing = True
        with self._lock:
            active = self._active
        if active is not None and not active.done.is_set():
            active.run.stop("the server is shutting down")
            timeout = safe_state_s(active.run.config) + 10.0
            if not active.done.wait(timeout):
                log.error("run %s did not end within %.0f s of the stop", active.run.id, timeout)
        if self.viewer is not None:
            try:
                self.viewer.stop()
            finally:
                self.viewer = None
        self._started = False

    # --- configuration -----------------------------------------------------
    def build_config(self, preset: str | None = None, overrides: dict | None = None,
                     config: dict | None = None) -> RunConfig:
        """The run config of a request, validated; ``InvalidConfig`` lists
        every bad field at once.

        Rig kind, in order: the request's own ``rig.kind``; else the kind of
        ``eadc serve --rig`` when it was given; else the preset's; else the
        engine default (first-order)."""
        if config is not None and (preset is not None or overrides is not None):
            raise InvalidConfig([{"key": "config", "value": None, "message":
                                  "give either a preset (with optional overrides) or a full config, not both"}])
        if config is not None:
            tree = self._with_rig_default(config)
            try:
                return RunConfig.model_validate(tree)
            except ValidationError as err:
                raise InvalidConfig(field_errors(err)) from None
        if preset is not None and preset not in PRESETS:
            raise InvalidConfig([{"key": "preset", "value": preset,
                                  "message": f"unknown preset; allowed: {', '.join(PRESETS)}"}])
        try:
            return build_config(preset, self._with_rig_default(overrides or {}))
        except ConfigError as err:
            cause = err.__cause__
            if isinstance(cause, ValidationError):
                raise InvalidConfig(field_errors(cause)) from None
            raise InvalidConfig([{"key": "(config)", "value": None, "message": str(err)}]) from None

    def _with_rig_default(self, tree: dict) -> dict:
        kind = self.settings.rig
        rig = tree.get("rig")
        if kind is None or (rig is not None and not isinstance(rig, dict)) or "kind" in (rig or {}):
            return tree
        tree = copy.deepcopy(tree)
        tree.setdefault("rig", {})["kind"] = kind
        return tree

    # --- runs --------------------------------------------------------------
    def start_run(self, cfg: RunConfig) -> RunEntry:
        """Create the run and start it in a worker thread; ``Conflict`` when
        the rig is busy.  Returns at once: see ``wait_started``."""
        with self._lock:
            busy = self._active
            if busy is not None and not busy.done.is_set():
                r = busy.run
                raise Conflict(
                    f"the rig is busy with run {r.id} ({r.config.preset or 'custom'}, {r.state}, "
                    f"{r.progress * 100:.0f} %): one run per rig at a time. Stop it with "
                    f"POST /api/runs/{r.id}/stop, or wait until it ends")
            if self.closing:
                raise Unavailable("the server is shutting down")
            run = Run(cfg, out_dir=self.recordings, data_dirs=self.settings.data_dirs)
            entry = RunEntry(run, SampleBuffer(cfg.dt, self.settings.stream_points, cfg.mode == "realtime"))
            run.subscribe(entry.buffer.listener)
            self._active = entry
            self._runs[run.id] = entry
            self._trim_runs()
            entry.thread = threading.Thread(target=self._work, args=(entry,), name=f"eadc-run-{run.id}",
                                            daemon=True)
            entry.thread.start()
        return entry

    def _work(self, entry: RunEntry) -> None:
        run = entry.run
        logger = self._live_logger(run)
        try:
            run.execute()
        except BaseException as exc:  # reported through the entry and the run's state
            entry.error = exc
            if run.state != "created":
                log.error("run %s failed: %s", run.id, exc)
        finally:
            if logger is not None:
                try:
                    logger.close()
                except Exception as exc:
                    log.warning("run %s: closing the Rerun logger: %s", run.id, exc)
            entry.done.set()

    def _live_logger(self, run: Run):
        """A Rerun logger subscribed to the run, or None (no viewer, or it
        failed: the run goes on without it)."""
        if self.viewer is None or self._rerun is None:
            return None
        cfg = run.config
        name = self._rerun.recording_name(cfg.preset, datetime.now(timezone.utc).isoformat())
        try:
            logger = self._rerun.LiveLogger(run.id, name, self.viewer.grpc_url,
                                            simulated=cfg.rig.kind in SIMULATED_RIGS,
                                            rate_hz=self.settings.rerun_rate)
        except Exception as exc:
            log.warning("run %s: no live Rerun view (%s)", run.id, exc)
            return None
        run.subscribe(logger.listener)
        return logger

    def wait_started(self, entry: RunEntry, timeout: float = 10.0) -> None:
        """Block until the run has been built and moves (or ``timeout``).  A
        run refused while building (a bad ground-motion file, an unstable
        rig, dt too large for the substructure) is removed again and raised
        as ``InvalidConfig``; nothing was recorded."""
        end = time.monotonic() + timeout
        run = entry.run
        while run.state == "created" and not entry.done.is_set() and time.monotonic() < end:
            time.sleep(0.002)
        if not (entry.done.is_set() and run.state == "created"):
            return
        with self._lock:
            self._runs.pop(run.id, None)
        exc = entry.error
        if isinstance(exc, (ValueError, NotImplementedError)):   # SignalFileError, ConfigError among them
            raise InvalidConfig(refusal(exc, run.config)) from None
        raise Unavailable(f"run {run.id} could not start: {type(exc).__name__}: {exc}")

    def entry(self, run_id: str) -> RunEntry:
        try:
            return self._runs[run_id]
        except KeyError:
            raise NotFound(f"no run {run_id!r} on this server (GET /api/runs lists them; "
                           "finished runs are also in GET /api/recordings)") from None

    def runs(self) -> list[RunEntry]:
        return list(reversed(self._runs.values()))

    def status(self, entry: RunEntry) -> dict:
        """``Run.status()`` with where its file is in this API.  The run is
        reported in a final state only once ``execute()`` has returned, i.e.
        once its recording is closed and can be downloaded whole."""
        run = entry.run
        s = run.status()
        if s["state"] in FINAL_STATES and not entry.done.is_set():
            s["state"] = "running"
        elif s["state"] == "created" and entry.done.is_set():   # refused while building, after POST answered
            s["state"], s["reason"] = "failed", f"refused before it started: {entry.error}"
        path = run.path
        s["recording_id"] = path.stem if path is not None and path.is_file() else None
        s["mode"] = run.config.mode
        s["rig"] = run.config.rig.kind
        return jsonable(s)

    def stop(self, run_id: str, max_wait: float = 30.0) -> RunEntry:
        """Put the run into its safe state at the next step and wait until
        the safe state is complete and the recording finished (at most
        ``max_wait`` s; the stop goes on after that).  Idempotent."""
        entry = self.entry(run_id)
        if not entry.done.is_set():
            entry.run.stop("stopped by the operator")
            entry.done.wait(min(max_wait, safe_state_s(entry.run.config) + 3.0))
        return entry

    def active_run(self) -> str | None:
        a = self._active
        return a.run.id if a is not None and not a.done.is_set() else None

    def _trim_runs(self) -> None:
        finished = [k for k, e in self._runs.items() if e.done.is_set()]
        for k in finished[:max(0, len(self._runs) - self.settings.keep_runs)]:
            del self._runs[k]

    # --- recordings --------------------------------------------------------
    def _path(self, rec_id: str) -> Path:
        if not _ID.match(rec_id):
            raise NotFound(f"no recording {rec_id!r}: ids are file names without .mcap "
                           "(GET /api/recordings lists them)")
        path = self.recordings / f"{rec_id}.mcap"
        if not path.is_file():
            raise NotFound(f"no recording {rec_id!r} in {self.recordings} (GET /api/recordings lists them)")
        return path

    def _writing(self, path: Path) -> str | None:
        """Id of the running run writing ``path``, if one is."""
        a = self._active
        if a is not None and not a.done.is_set() and a.run.path is not None and a.run.path.resolve() == path:
            return a.run.id
        return None

    def _summary(self, path: Path) -> dict:
        st = path.stat()
        key = (st.st_mtime_ns, st.st_size)
        cached = self._summaries.get(path)
        if cached is not None and cached[0] == key:
            return cached[1]
        try:
            s = summary(path)
            cfg = s.get("config") or {}
            info = s.get("info") or {}
            dt = cfg.get("dt")
            out = {
                "id": path.stem, "run_id": s["run_id"], "preset": s.get("preset") or None,
                "start_time": s.get("start_time"), "state": s["state"], "reason": s.get("reason"),
                "duration_s": s["n_steps"] * dt if dt else None, "n_steps": s["n_steps"],
                "n_events": s["n_events"], "mode": cfg.get("mode"), "dt": dt,
                "rig": (cfg.get("rig") or {}).get("kind"), "excitation": info.get("excitation"),
                "metrics": s.get("metrics") or {}, "complete": s["complete"],
                "size_bytes": s["size_bytes"], "recovered_note": s.get("recovered_note"),
                "config": cfg, "info": info, "_start_ns": s.get("start_ns") or 0,
            }
        except (RecordingError, OSError) as exc:
            out = {"id": path.stem, "state": "unreadable", "error": str(exc), "size_bytes": st.st_size,
                   "_start_ns": st.st_mtime_ns}
        out = jsonable(out)
        self._summaries[path] = (key, out)
        return out

    def _present(self, s: dict, detail: bool = False) -> dict:
        out = {k: v for k, v in s.items() if not k.startswith("_")}
        if not detail:
            out.pop("config", None)
            out.pop("info", None)
        if self._writing(self.recordings / f"{s['id']}.mcap"):
            out["state"] = "running"
        return out

    def recordings_list(self) -> list[dict]:
        paths = sorted(self.recordings.glob("*.mcap"))
        summaries = [self._summary(p) for p in paths if p.is_file()]
        for gone in set(self._summaries) - set(paths):
            self._summaries.pop(gone, None)
        summaries.sort(key=lambda s: s.get("_start_ns") or 0, reverse=True)
        return [self._present(s) for s in summaries]

    def recording(self, rec_id: str) -> dict:
        summary = self._summary(self._path(rec_id))
        out = self._present(summary, detail=True)
        report = optional_module("engine.report")
        has_ns = bool((summary.get("info") or {}).get("substructure"))
        out["figures"] = list(report.figures_for(summary.get("config") or {}, has_ns) if report else ())
        out["replays"] = self.replays(rec_id)
        return out

    def recording_path(self, rec_id: str) -> Path:
        return self._path(rec_id)

    def delete_recording(self, rec_id: str) -> None:
        path = self._path(rec_id)
        writer = self._writing(path)
        if writer:
            raise Conflict(f"recording {rec_id} is being written by run {writer}, which is running: "
                           f"stop it first with POST /api/runs/{writer}/stop")
        path.unlink()
        self._summaries.pop(path, None)

    @staticmethod
    def figures() -> tuple[str, ...]:
        report = optional_module("engine.report")
        return tuple(getattr(report, "FIGURES", ())) if report else ()

    def figure(self, rec_id: str, name: str) -> bytes:
        """PNG bytes of one report figure (``engine.report.render_figure``),
        cached by file, modification time and figure."""
        path = self._path(rec_id)
        report = optional_module("engine.report")
        if report is None:
            raise Unavailable("report figures are not available: engine.report is not installed")
        if name not in report.FIGURES:
            raise NotFound(f"no report figure {name!r}; allowed: {', '.join(report.FIGURES)}")
        key = (path, path.stat().st_mtime_ns, name)
        with self._figure_lock:     # matplotlib is not thread-safe
            png = self._figures.get(key)
            if png is None:
                try:
                    png = report.render_figure(path, name)
                except RecordingError as exc:
                    raise Conflict(f"recording {rec_id} cannot be read: {exc}") from None
                except KeyError as exc:  # a figure that does not apply to this run
                    raise NotFound(exc.args[0]) from None
                self._figures[key] = png
                while len(self._figures) > 64:
                    self._figures.popitem(last=False)
        return png

    def replay(self, rec_id: str, speed) -> dict:
        """Stream a recording into the viewer as a new Rerun recording, in a
        thread of its own (``server.rerun_log.replay`` returns when it is
        done); the file is only read.  Returns the replay's entry."""
        path = self._path(rec_id)
        if self.viewer is None or self._rerun is None:
            raise Unavailable("the Rerun viewer is not running on this server (started with --no-viewer, "
                              "or rerun is not available): replay from the command line with "
                              f"`eadc replay {path}` instead")
        if self._writing(path):
            raise Conflict(f"recording {rec_id} is still being written: its run is live in the viewer "
                           "already; replay it once the run has ended")
        try:
            summary(path)
        except RecordingError as exc:
            raise Conflict(f"recording {rec_id} cannot be replayed: {exc}") from None
        replay = {"replay_id": f"{rec_id}-replay-{secrets.token_hex(3)}", "recording_id": rec_id,
                  "speed": speed, "state": "replaying", "rerun_recording_id": None, "error": None}
        grpc_url = self.viewer.grpc_url

        def work():
            try:
                replay["rerun_recording_id"] = str(self._rerun.replay(path, speed, connect=grpc_url))
                replay["state"] = "done"
            except Exception as exc:
                replay["state"], replay["error"] = "failed", f"{type(exc).__name__}: {exc}"
                log.warning("replay of %s failed: %s", rec_id, exc)

        with self._lock:
            self._replays.setdefault(rec_id, []).append(replay)
            del self._replays[rec_id][:-10]
        threading.Thread(target=work, name=f"eadc-replay-{rec_id}", daemon=True).start()
        return replay

    def replays(self, rec_id: str) -> list[dict]:
        return [dict(r) for r in self._replays.get(rec_id, ())]

    def viewer_info(self) -> dict | None:
        v = self.viewer
        if v is None:
            return None
        return {"web_url": v.web_url, "grpc_url": v.grpc_url,
                "web_port": self.settings.web_port, "grpc_port": self.settings.grpc_port}

    def health(self) -> dict:
        return {"status": "ok", "version": __version__, "active_run": self.active_run(),
                "rig": self.settings.rig, "recordings": str(self.recordings),
                "viewer": self.viewer_info(), "token_required": self.settings.token is not None,
                "figures": list(self.figures())}

    def presets(self) -> list[dict]:
        return [{"name": name, "description": DESCRIPTIONS.get(name, ""),
                 "config": self.build_config(preset=name).model_dump(mode="json")} for name in PRESETS]
