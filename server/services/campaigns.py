"""Campaigns from the API: many headless simulation runs on a local Dask
cluster (``engine.campaign``), one campaign at a time, each in its own
folder of the campaigns folder (``eadc serve --campaigns DIR``).

A campaign never touches the rig: its samples run on simulated rigs only
(``engine.campaign`` refuses a network rig).  Its workers take every core,
so it is refused while a realtime run is live, and a realtime run is
refused while it runs (``RunService`` asks ``busy()``).  The files a spec
names follow the server's rules: ``config`` an inline table, or a file in
the data folders (``eadc serve --data-dir``); ``rehearse`` a recording id of
the recordings folder.  The folder holds the results (``results.parquet``)
and, once asked for, the report (``report.md`` and its figures); the list
of campaigns is read from the folders.  A campaign folder (or its results
file) that is a symbolic link is refused (403) and listed ``unreadable``:
it is never read, nor is a report written into it.
"""
from __future__ import annotations

import logging
import re
import secrets
import stat
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from engine.jsonable import jsonable

from ..errors import Conflict, Forbidden, InvalidConfig, NotFound, Unavailable
from ..settings import Settings
from .recordings import RecordingService

log = logging.getLogger("eadc.server")

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,120}$")
RESULTS = "results.parquet"
REPORT = "report.md"


class _Stopped(Exception):
    """The operator stopped the campaign (raised from its progress callback)."""


@dataclass
class CampaignEntry:
    id: str
    folder: Path
    spec: dict
    state: str = "running"          # running, completed, stopped, failed
    reason: str | None = None
    done: int = 0
    failed: int = 0
    total: int = 0
    started_at: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    summary: dict | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    finished: threading.Event = field(default_factory=threading.Event)

    def status(self) -> dict:
        return jsonable({"id": self.id, "state": self.state, "reason": self.reason, "done": self.done,
                         "failed": self.failed, "total": self.total,
                         "progress": self.done / self.total if self.total else (1.0 if self.state != "running" else 0.0),
                         "started_at": self.started_at, "summary": self.summary, "spec": self.spec})


class CampaignService:
    def __init__(self, settings: Settings, recordings: RecordingService):
        self.settings = settings
        self.recordings = recordings
        self.folder = Path(settings.campaigns).expanduser().resolve()
        self._lock = threading.Lock()
        self._entries: dict[str, CampaignEntry] = {}
        self._earlier: dict[Path, tuple[tuple, CampaignEntry]] = {}   # folder -> (its files' stat, entry)
        self._active: CampaignEntry | None = None
        self.realtime_live = lambda: None   # RunService sets it: the id of a live realtime run, or None

    # --- state -------------------------------------------------------------
    def busy(self) -> str | None:
        """The id of the campaign running now, or None."""
        a = self._active
        return a.id if a is not None and not a.finished.is_set() else None

    def close(self) -> None:
        a = self._active
        if a is not None and not a.finished.is_set():
            a.stop.set()
            a.finished.wait(30)

    # --- starting ----------------------------------------------------------
    def start(self, tree: dict, workers: int | None = None) -> CampaignEntry:
        """Check the spec (``InvalidConfig`` naming what is wrong), then run
        it in a thread; ``Conflict`` while a realtime run is live or another
        campaign runs."""
        from engine.campaign.spec import SpecError, parse_spec

        tree = dict(tree)
        live = self.realtime_live()
        if live:
            raise Conflict(f"a realtime run is live ({live}): a campaign's workers would take the loop's core. "
                           "Wait until it ends, or stop it with POST /api/runs/{id}/stop")
        config = tree.pop("config", None)
        rehearse = tree.pop("rehearse", None)
        try:
            spec = parse_spec(tree, self.folder)
        except SpecError as exc:
            raise InvalidConfig([{"key": "spec", "value": None, "message": str(exc)}]) from None
        if config is not None:
            spec.config = self._base_config(config)
            spec.preset = spec.preset or spec.config.pop("preset", None)
            spec.config.pop("preset", None)
        try:
            self._check_size(spec)
        except SpecError as exc:
            raise InvalidConfig([{"key": "spec", "value": None, "message": str(exc)}]) from None
        if rehearse is not None:
            spec.rehearse = self._recording(rehearse)
        try:   # every sample is built and checked before anything runs
            if spec.rehearse is None:
                self._check_samples(spec)
        except SpecError as exc:
            raise InvalidConfig([{"key": "spec", "value": None, "message": str(exc)}]) from None
        with self._lock:
            if self.busy():
                raise Conflict(f"campaign {self._active.id} is running ({self._active.done} of "
                               f"{self._active.total} samples): one at a time. Stop it with "
                               f"POST /api/campaigns/{self._active.id}/stop, or wait")
            stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
            cid = f"{stamp}-{spec.preset or 'custom'}-{secrets.token_hex(2)}"
            entry = CampaignEntry(cid, self.folder / cid, jsonable({**tree, "config": config, "rehearse": rehearse}))
            spec.source = f"POST /api/campaigns ({cid})"
            entry.folder.mkdir(parents=True)
            self._entries[cid] = entry
            self._active = entry
        threading.Thread(target=self._work, args=(entry, spec, workers), name=f"eadc-campaign-{cid}",
                         daemon=True).start()
        return entry

    def _check_size(self, spec) -> None:
        """Refuse a campaign above the server's bounds (``--max-campaign-samples``,
        ``--max-campaign-hours``) from the spec's numbers alone, before any
        sample is made: planning costs time and memory per sample."""
        from engine.campaign.spec import longest_duration, sample_count

        n, limit = sample_count(spec), self.settings.max_campaign_samples
        if n > limit:
            raise InvalidConfig([{"key": "spec", "value": None, "message":
                                  f"the campaign has {n:,} samples (grid x random n x repeats), more than the "
                                  f"{limit:,} this server runs in one campaign: split it into several, or ask "
                                  "the operator to raise eadc serve --max-campaign-samples"}])
        longest = longest_duration(spec)
        most = self.settings.max_campaign_hours
        if n * longest > most * 3600.0:
            hours = n * longest / 3600.0
            raise InvalidConfig([{"key": "spec", "value": None, "message":
                                  f"the campaign simulates up to {hours:,.4g} h ({n:,} samples x {longest:g} s), "
                                  f"more than the {most:g} h this server runs in one campaign: shorten "
                                  "duration, use fewer samples, or ask the operator to raise eadc serve "
                                  "--max-campaign-hours"}])

    def _check_samples(self, spec) -> None:
        """Plan every sample (``SpecError`` for a bad one) and check the
        files they name (``engine.files.USER_FILE_KEYS``: a ground motion,
        an RLS-FIR calibration) against the data folders: refused here, the
        campaign does not start (the workers refuse them too)."""
        from engine.campaign.spec import iter_plan
        from engine.files import USER_FILE_KEYS, FileRefused, confine

        files = set()
        for sample in iter_plan(spec):
            for key in USER_FILE_KEYS:
                section, field = key.split(".")
                name = (sample.config.get(section) or {}).get(field)
                if name is not None and (key, name) not in files:
                    files.add((key, name))
                    try:
                        confine(name, key=key, data_dirs=self.settings.data_dirs)
                    except FileRefused as exc:
                        raise InvalidConfig([{"key": f"spec.{key}", "value": name,
                                              "message": str(exc)}]) from None

    def _base_config(self, config) -> dict:
        """An inline config table, or a TOML file inside the data folders."""
        if isinstance(config, dict):
            return dict(config)
        if not isinstance(config, str):
            raise InvalidConfig([{"key": "spec.config", "value": config, "message":
                                  "allowed: an inline config table, or the name of a TOML file in the "
                                  "server's data folders (eadc serve --data-dir)"}])
        from engine.toml_file import TomlFileError, read_toml

        try:
            return read_toml(config, what="config file", key="spec.config", data_dirs=self.settings.data_dirs)
        except TomlFileError as exc:
            raise InvalidConfig([{"key": "spec.config", "value": config, "message": str(exc)}]) from None

    def _recording(self, rec_id) -> Path:
        """``rehearse``: a recording of this server, by id."""
        if not isinstance(rec_id, str):
            raise InvalidConfig([{"key": "spec.rehearse", "value": rec_id,
                                  "message": "allowed: the id of a recording (GET /api/recordings)"}])
        try:
            path = self.recordings.readable(rec_id, "rehearsed")
            self.recordings.refuse_too_large(rec_id, path, "rehearsed")   # identifying the rig decodes it whole
            return path
        except (NotFound, Conflict) as exc:
            raise InvalidConfig([{"key": "spec.rehearse", "value": rec_id, "message": str(exc)}]) from None

    def _work(self, entry: CampaignEntry, spec, workers: int | None) -> None:
        from engine.campaign.runner import run_campaign

        def progress(done, failed, total):
            entry.done, entry.failed, entry.total = done, failed, total
            if entry.stop.is_set():
                raise _Stopped()

        try:
            entry.summary = run_campaign(spec, entry.folder, workers=workers or self.settings.campaign_workers,
                                         progress=progress, data_dirs=self.settings.data_dirs)
            entry.state = "completed"
        except _Stopped:
            entry.state, entry.reason = "stopped", "stopped by the operator; the samples done are kept"
        except Exception as exc:   # reported through the entry
            log.error("campaign %s failed: %s", entry.id, exc)
            entry.state, entry.reason = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            entry.finished.set()

    # --- watching ----------------------------------------------------------
    def entry(self, cid: str) -> CampaignEntry:
        if not _ID.match(cid):
            raise NotFound(f"no campaign {cid!r}: GET /api/campaigns lists them")
        e = self._entries.get(cid)
        if e is not None:
            return e
        folder = self.folder / cid
        if not (folder / RESULTS).is_file():
            raise NotFound(f"no campaign {cid!r}: GET /api/campaigns lists them")
        _refuse_links(cid, folder)
        return self._from_folder(folder)

    def _from_folder(self, folder: Path) -> CampaignEntry:
        """A campaign of an earlier server: what its results file says (read
        again only when the file or its folder changed: the list is polled)."""
        from engine.campaign.store import read_states

        results, where = (folder / RESULTS).stat(), folder.stat()
        key = (results.st_mtime_ns, results.st_size, where.st_mtime_ns)
        cached = self._earlier.get(folder)
        if cached is not None and cached[0] == key:
            return cached[1]
        states, meta = read_states(folder / RESULTS)   # the state column only: the list is polled
        failed = sum(1 for state in states if state != "completed")
        entry = CampaignEntry(folder.name, folder, {"spec": meta.get("spec")}, state="completed",
                              done=len(states), failed=failed, total=len(states),
                              started_at=datetime.fromtimestamp(where.st_mtime, timezone.utc)
                              .isoformat(timespec="seconds"))
        entry.finished.set()        # it ended with its server: a stop has nothing to wait for
        self._earlier[folder] = (key, entry)
        return entry

    def list(self) -> list[dict]:
        names = set(self._entries)
        if self.folder.is_dir():
            names |= {p.name for p in self.folder.iterdir() if (p / RESULTS).is_file()}
        out = []
        for name in sorted(names, reverse=True):
            try:
                out.append(self.entry(name).status())
            except Exception as exc:   # an unreadable folder is listed as such, never a 500
                out.append({"id": name, "state": "unreadable", "reason": str(exc)})
        return out

    def stop(self, cid: str, wait: float = 30.0) -> CampaignEntry:
        e = self.entry(cid)
        if not e.finished.is_set():
            e.stop.set()
            e.finished.wait(wait)
        return e

    def report(self, cid: str) -> dict:
        """Write (or rewrite) the campaign's report; its Markdown and figures."""
        from engine.campaign.report import write_campaign_report

        e = self.entry(cid)
        if not e.finished.is_set() and e.id in self._entries and e.state == "running":
            raise Conflict(f"campaign {cid} is still running ({e.done} of {e.total}): its report comes when "
                           "it ends")
        if not (e.folder / RESULTS).is_file():
            raise NotFound(f"campaign {cid} has no results yet")
        from engine.campaign.store import ResultsError

        t0 = time.monotonic()
        try:
            files = write_campaign_report(e.folder)
        except ResultsError as exc:
            raise NotFound(str(exc)) from None
        md = e.folder / REPORT
        return {"id": cid, "markdown": md.read_text() if md.is_file() else "",
                "figures": sorted(p.name for p in files if p.suffix == ".png"),
                "seconds": time.monotonic() - t0}

    def file(self, cid: str, name: str) -> Path:
        """A figure or the results of a campaign: regular files in its folder only."""
        e = self.entry(cid)
        if not re.match(r"^[A-Za-z0-9][A-Za-z0-9._-]*\.(png|parquet|md)$", name):
            raise NotFound(f"no file {name!r} in campaign {cid}")
        p = e.folder / name
        if p.is_symlink() or not p.is_file():
            raise NotFound(f"no file {name!r} in campaign {cid} (GET /api/campaigns/{cid}/report writes the figures)")
        return p


def _refuse_links(cid: str, folder: Path) -> None:
    """A campaign of the folder is a real folder holding a regular results
    file: a symbolic link (to the folder or to its results) could point
    anywhere, and the report would be written there."""
    for p, what in ((folder, "folder"), (folder / RESULTS, f"results file ({RESULTS})")):
        st = p.lstat()
        if stat.S_ISLNK(st.st_mode):
            raise Forbidden(f"campaign {cid}: its {what} is a symbolic link, and only real folders of the "
                            "campaigns folder are read (and have reports written into them): replace the link "
                            "with a copy")
        if not (stat.S_ISDIR if p is folder else stat.S_ISREG)(st.st_mode):
            raise Forbidden(f"campaign {cid}: its {what} is not a regular {'folder' if p is folder else 'file'}")


def unavailable_without_dask() -> None:
    """Raise ``Unavailable`` when dask is not installed."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise Unavailable("campaigns need dask[distributed], which is not installed") from None
