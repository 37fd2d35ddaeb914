"""The rig: one run at a time, the runs table, and each run's live tap.

A run is ``engine.run.Run``: its ``execute()`` runs in a worker thread here
(the engine runs the compiled loop in a further thread without the GIL and
drains its ring in ours).  The run has one listener, its ``LiveTap``, which
only appends; the WebSocket clients and the Rerun logger read the tap.

The engine decides what a run holds to (its limits, its stop plan, whether
its rig is simulated) and when it is final; the service reads what the run
built and passes it on.  Its own end of a run (the tap finished, the file
handed to the index, the alarm log) runs as the run's ``on_end`` hook,
before the engine shows the final state.

Only the newest run keeps its tap (a few MB, fixed): an older finished run
is its status and summary, its file holds the rest.
"""
from __future__ import annotations

import copy
import errno
import ipaddress
import logging
import threading
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field

from pydantic import ValidationError

from engine import safety
from engine.config import ConfigError, OpenSeesSubstructure, RunConfig
from engine.jsonable import jsonable
from engine.presets import DESCRIPTIONS, PRESETS, build_config
from engine.rigs import is_simulated, reports_force
from engine.rigs.openfresco import OpenFrescoError
from engine.run import Run, config_plan

from ..errors import (BadGateway, Conflict, Forbidden, InsufficientStorage, InvalidConfig, NotFound,
                      Unavailable, field_errors, refusal)
from ..settings import Settings, rig_host_allowed
from ..tap import LiveTap
from .recordings import RecordingService
from .viewer import ViewerService

log = logging.getLogger("eadc.server")

STREAM_SHARE_HZ = 20.0   # stream messages per second each client gets with every seat taken


def describe_failure(exc: BaseException | None) -> str:
    """An error that ended a run, for its answer and its status: a network
    rig's connection failure as what happened (``OpenFrescoError.public``:
    refused, timed out, bad handshake), never the bytes its peer sent."""
    if isinstance(exc, OpenFrescoError):
        return exc.public
    return str(exc)


class TooManyClients(Exception):
    """Every stream seat is taken (``Settings.max_stream_clients``)."""


@dataclass
class RunEntry:
    """A run the server started, with what it needs around it."""

    run: Run
    tap: LiveTap | None
    thread: threading.Thread | None = None
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


class RunService:
    def __init__(self, settings: Settings, recordings: RecordingService, viewer: ViewerService):
        self.settings = settings
        self.recordings = recordings
        self.viewer = viewer
        self.closing = False
        self._lock = threading.Lock()
        self._runs: OrderedDict[str, RunEntry] = OrderedDict()
        self._active: RunEntry | None = None
        self._clients = 0
        self.campaign_running = lambda: None   # Services sets it: the id of a running campaign, or None
        self.alarms = None                     # Services sets it: the AlarmLog a latching end goes to

    def close(self) -> None:
        """Stop the running test and wait for its safe state to complete and
        its recording to be finished."""
        self.closing = True
        with self._lock:
            active = self._active
        if active is not None and not active.done.is_set():
            active.run.stop("the server is shutting down")
            timeout = active.run.stop_wait_s()
            if not active.done.wait(timeout):
                log.error("run %s did not end within %.0f s of the stop", active.run.id, timeout)

    # --- configuration -----------------------------------------------------
    def build_config(self, preset: str | None = None, overrides: dict | None = None,
                     config: dict | None = None) -> RunConfig:
        """The run config of a request, validated; ``InvalidConfig`` lists
        every bad field at once.  May be slow for a large config: callers
        on the event loop run it in a thread.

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
            if err.errors is not None:   # a failed validation: every bad field
                raise InvalidConfig(err.errors) from None
            raise InvalidConfig([{"key": err.key or "(config)", "value": err.value, "message": str(err)}]) from None

    def _with_rig_default(self, tree: dict) -> dict:
        kind = self.settings.rig
        rig = tree.get("rig")
        if kind is None or (rig is not None and not isinstance(rig, dict)) or "kind" in (rig or {}):
            return tree
        tree = copy.deepcopy(tree)
        tree.setdefault("rig", {})["kind"] = kind
        return tree

    def plan(self, cfg: RunConfig) -> dict:
        """What a run of ``cfg`` would hold to before it starts (POST /api/config/plan)."""
        return jsonable(config_plan(cfg))

    def presets(self) -> list[dict]:
        return [{"name": name, "description": DESCRIPTIONS.get(name, ""),
                 "config": self.build_config(preset=name).model_dump(mode="json")} for name in PRESETS]

    # --- runs --------------------------------------------------------------
    def check_network_rig(self, cfg: RunConfig) -> None:
        """A network rig connects only to an address of ``eadc serve
        --rig-host``, and only on a server with a token (the request has
        shown it: ``require_token``); else ``Forbidden``, before any
        connection is tried."""
        sub = cfg.substructure
        if isinstance(sub, OpenSeesSubstructure) and not (_loopback(sub.host) or
                                           rig_host_allowed(self.settings.rig_hosts, sub.host, sub.port)):
            raise Forbidden(f"substructure.host = {sub.host}: this server lets a run listen for OpenSees only on "
                            f"a loopback address, or on one the operator allowed with eadc serve --rig-host "
                            f"HOST[:PORT]; nothing was opened")
        rig = cfg.rig
        if is_simulated(rig):
            return
        where = f"[{rig.host}]:{rig.port}" if ":" in rig.host else f"{rig.host}:{rig.port}"
        if not rig_host_allowed(self.settings.rig_hosts, rig.host, rig.port):
            allowed = ", ".join(self.settings.rig_hosts) or "none"
            raise Forbidden(f"rig.host and rig.port = {where}: this server connects a network rig "
                            f"(rig.kind = {rig.kind}) only to the addresses the operator allowed with eadc serve "
                            f"--rig-host HOST[:PORT] (allowed now: {allowed}); nothing was connected")
        if self.settings.token is None:
            raise Forbidden(f"a network rig (rig.kind = {rig.kind}) moves a real rig: this server has no token, "
                            "so it starts none; start the server with --token TOKEN (or $EADC_TOKEN) and send "
                            "'Authorization: Bearer TOKEN'")

    def start_run(self, cfg: RunConfig) -> RunEntry:
        """Create the run and start it in a worker thread.  Refused with
        ``Forbidden`` for a network rig the server may not connect
        (``check_network_rig``), ``Conflict`` when the rig is busy,
        ``Unavailable`` while the server shuts down, and as
        ``RecordingService.check_room`` says when the recordings folder
        cannot take a run.  Returns at once: see ``wait_started``."""
        self.check_network_rig(cfg)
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
            campaign = self.campaign_running()
            if campaign and cfg.mode == "realtime":
                raise Conflict(f"campaign {campaign} is running: its workers take every core, which a realtime "
                               f"run needs. Stop it with POST /api/campaigns/{campaign}/stop, or wait until it "
                               "ends (a fast-mode run is allowed)")
            self.recordings.check_room()
            for _ in range(100):     # a run id is a second and 2 random bytes: back-to-back runs may meet
                run = Run(cfg, out_dir=self.recordings.folder, data_dirs=self.settings.data_dirs)
                if not run.path.exists():
                    break
            else:
                raise Unavailable(f"no free run id in {self.recordings.folder}: try again in a second")
            if busy is not None and busy.tap is not None:
                busy.tap.release()       # only the newest run keeps its tap (the old run still holds its listener)
                busy.tap = None
            entry = RunEntry(run, LiveTap(cfg.dt, self.settings.display_rate, actuators=cfg.rig.ACTUATORS))
            run.subscribe(entry.tap.listener)
            run.on_end(lambda final, entry=entry, tap=entry.tap: self._ended(entry, tap, final))
            self.recordings.begin_writing(run.path, run.id)
            self._active = entry
            self._runs[run.id] = entry
            self._trim_runs()
            entry.thread = threading.Thread(target=self._work, args=(entry,), name=f"eadc-run-{run.id}",
                                            daemon=True)
            entry.thread.start()
        return entry

    def _work(self, entry: RunEntry) -> None:
        run = entry.run
        try:
            run.execute()
        except BaseException as exc:  # reported through the entry and the run's state
            entry.error = exc
            if run.refused is None:
                log.error("run %s failed: %s", run.id, exc)
        finally:
            entry.done.set()

    def _ended(self, entry: RunEntry, tap: LiveTap, final: dict) -> None:
        """The run has ended (its ``on_end`` hook; ``tap`` its own, which a
        newer run may have taken off the entry; ``final`` its final
        status): before the engine shows the final state, so whoever sees
        it finds the tap whole, the file in the index and the alarm latched."""
        run = entry.run
        try:
            tap.finish()
            self.recordings.end_writing(run.path)
            if run.refused is not None:   # refused while building, or its file could not be made
                self.recordings.discard(run.path)   # ours: the id was free when the run was made
            elif self.alarms is not None:
                self.alarms.run_ended(final)
        except Exception:   # the engine drops what a hook raises: say it here
            log.exception("run %s: the server's end of the run failed", run.id)

    def realtime_live(self) -> str | None:
        """The id of the realtime run under way, or None."""
        a = self._active
        if a is not None and not a.done.is_set() and a.run.config.mode == "realtime":
            return a.run.id
        return None

    def wait_started(self, entry: RunEntry, timeout: float = 10.0) -> None:
        """Block until the run has been built and moves (or ``timeout``).  A
        run refused while building (a bad ground-motion file, an unstable
        rig, dt too large for the substructure) is removed again and raised
        as ``InvalidConfig``; one whose file cannot be written as
        ``InsufficientStorage`` (a full disk) or ``Unavailable``.  Nothing
        is left in the recordings folder."""
        end = time.monotonic() + timeout
        run, tap = entry.run, entry.tap
        while run.state == "created" and not entry.done.is_set() and time.monotonic() < end:
            time.sleep(0.002)
        if not (entry.done.is_set() and run.state == "created"):
            # moving (or slow to build): into the viewer; the tap holds the whole run, so a late start loses nothing
            if tap is not None:
                self.viewer.follow(run.id, run.config.preset, run.simulated,
                                   reports_force(run.config.rig.model_dump(mode="json")), tap,
                                   opensees=run.config.substructure.EXTERNAL, actuators=run.config.rig.ACTUATORS)
            return
        with self._lock:
            self._runs.pop(run.id, None)
        exc = entry.error
        if isinstance(exc, OpenFrescoError):   # the network rig's peer: what happened, never what it sent
            raise BadGateway(f"run {run.id} could not start: {exc.public}")
        if isinstance(exc, OSError) and not isinstance(exc, ConnectionError) and exc.errno is not None:   # the file
            cls = InsufficientStorage if exc.errno in (errno.ENOSPC, errno.EDQUOT) else Unavailable
            raise cls(f"run {run.id} could not start: its recording {run.path} cannot be written "
                      f"({exc.strerror or exc}); free space in, or fix, the recordings folder "
                      f"{self.recordings.folder}")
        if isinstance(exc, (ValueError, NotImplementedError)):   # SignalFileError, ConfigError among them
            raise InvalidConfig(refusal(exc, run.config)) from None
        raise Unavailable(f"run {run.id} could not start: {type(exc).__name__}: {describe_failure(exc)}")

    def entry(self, run_id: str) -> RunEntry:
        try:
            return self._runs[run_id]
        except KeyError:
            raise NotFound(f"no run {run_id[:80]!r} on this server (GET /api/runs lists them; "
                           "finished runs are also in GET /api/recordings)") from None

    def runs(self) -> list[RunEntry]:
        return list(reversed(self._runs.values()))

    def status(self, entry: RunEntry, config: bool = True) -> dict:
        """``Run.status()`` with where its file is in this API, its interlock
        limits and what a stop would do now, as the run holds to them (and
        its config, unless ``config`` is False: the stream's status).  The
        engine shows a final state only once the recording is finished and
        the service's end of the run is done (``_ended``)."""
        run = entry.run
        cfg = run.config
        s = run.status()
        if run.refused is not None:
            # refused while building, after POST answered (a slow build): it never moved
            s["reason"] = f"refused before it started: {describe_failure(run.refused)}"
            s["state"] = s["verdict"] = "failed"
            s["cause"] = "error"
        path = run.path
        s["recording_id"] = path.stem if path is not None and path.is_file() else None
        s["mode"] = cfg.mode
        s["rig"] = cfg.rig.kind
        s["compensator"] = cfg.compensator.kind
        s["safety"] = run.limits
        s["stop_plan"] = run.stop_plan(s["latest"].get("r"))
        s["has_force"] = reports_force(cfg.rig.model_dump(mode="json"))
        if cfg.rig.ACTUATORS > 1:
            # the dashboard lays out each actuator from it; a one-actuator run's status
            # keeps its keys, as its recording's metadata does
            s["actuators"] = cfg.rig.ACTUATORS
            # each actuator's limits as its interlocks hold to them (the run's own answer)
            s["actuator_safety"] = run.actuator_limits
        if config:
            s["config"] = cfg.model_dump(mode="json")
        return jsonable(s)

    def stop(self, run_id: str, max_wait: float = 30.0) -> RunEntry:
        """Put the run into its safe state at the next step and wait until
        the safe state is complete and the recording finished (at most
        ``max_wait`` s; the stop goes on after that).  Idempotent."""
        entry = self.entry(run_id)
        if not entry.done.is_set():
            entry.run.stop("stopped by the operator")
            entry.done.wait(min(max_wait, entry.run.stop_wait_s()))
        return entry

    def emergency_stop(self, run_id: str, max_wait: float = 30.0) -> RunEntry:
        """The shortest way to rest that is never a jump (``Run.emergency_stop``:
        one step of hold, then a ramp at rig.safety.max_rate, or over
        emergency_ramp_time without one); shortens a stop under way.  Waits
        as ``stop`` does.  Idempotent."""
        entry = self.entry(run_id)
        if not entry.done.is_set():
            entry.run.emergency_stop("emergency stop by the operator")
            entry.done.wait(min(max_wait, entry.run.stop_wait_s(emergency=True)))
        return entry

    def acknowledge(self, client: str | None) -> dict:
        """An operator acknowledges the alarms: into the alarm log, and into
        the live run's events (and recording) if a run is on the rig."""
        live = self.active_run()
        entry = self.alarms.acknowledge(client, live)
        if live is not None:
            active = self._active
            active.run.acknowledge(f"alarms acknowledged by the operator at {entry['wall']} from {client or '?'}",
                                   {"client": client, "wall": entry["wall"]})
        return entry

    def active_run(self) -> str | None:
        a = self._active
        return a.run.id if a is not None and not a.done.is_set() else None

    def _trim_runs(self) -> None:
        finished = [k for k, e in self._runs.items() if e.done.is_set()]
        for k in finished[:max(0, len(self._runs) - self.settings.keep_runs)]:
            del self._runs[k]

    # --- stream clients ----------------------------------------------------
    @contextmanager
    def stream_seat(self):
        """One of ``max_stream_clients`` seats for a WebSocket client;
        ``TooManyClients`` when all are taken."""
        with self._lock:
            if self._clients >= self.settings.max_stream_clients:
                raise TooManyClients()
            self._clients += 1
        try:
            yield
        finally:
            with self._lock:
                self._clients -= 1

    def stream_rate(self, requested: float) -> float:
        """Messages per second for a client that asked for ``requested``:
        the clients share ``max_stream_clients * STREAM_SHARE_HZ`` evenly,
        so together they never cost more than that, however many there are."""
        return min(requested, STREAM_SHARE_HZ * self.settings.max_stream_clients / max(1, self._clients))

    @property
    def stream_clients(self) -> int:
        return self._clients


def _loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or localhost: reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
