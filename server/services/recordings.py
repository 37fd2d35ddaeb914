"""The recordings folder: its run files, read from the files themselves.

Only regular files directly in the folder are recordings: a symbolic link
(which could point anywhere, /etc/passwd included) is listed as unreadable
and never opened; files are opened with ``O_NOFOLLOW`` so a link swapped in
after the check is refused too.

The file of a running run is being written: it is listed ``running``, and
its download, deletion and replay are refused (409) until the run ends.  A
download is a snapshot: the bytes the file had when it was opened, with
that length, so a file that changes on disk never breaks the answer.

``check_room`` refuses a start while the folder cannot take a run: 507
when its free space is below ``Settings.min_free_mb``, 503 when it cannot
be written at all (a read-only mount, a missing permission).

An operator's notes on a recording live beside it in ``<id>.notes.json``
(``{"text", "updated_at"}``), written whole to a temporary file and renamed
over the old one, and deleted with the recording: the MCAP file, the run's
single source of truth, is never rewritten.  ``signals`` decimates a
finished file for plotting (``server.envelope``).

The list is read from the folder's index (``server.index``), never by
opening every file.  The index is reconciled with the folder (a sweep: one
``lstat`` per file, and the summary of each file whose signature changed):
at start, before the server answers (a rebuild prints its progress); when a
list finds the folder's own modification time changed (a file copied in,
deleted or renamed by hand, a run's new file, a recovered file); every
``Settings.index_sweep_s`` in a background thread (a file rewritten in
place); and at once for what this server does itself (a run that ends, a
deletion, notes saved).  Every row a list answers is first checked against
its file's and its notes' signature and read again if either changed, so a
row never says what its file does not.  Rows of a file being written are
``running``; a server killed meanwhile leaves them so, and its successor
reads them again at start.
"""
from __future__ import annotations

import errno
import io
import json
import logging
import os
import re
import shutil
import stat
import tempfile
import threading
import time
import warnings
from collections import OrderedDict
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO, Iterator

from engine import report
from engine.jsonable import jsonable
from engine.campaign.spec import sample_key
from engine.recording import RecordingError, RecordingWarning, summary
from engine.recording.export import ExportError
from engine.recording.export import check as export_check
from engine.recording.export import export as export_file
from engine.recording.export import sidecar as export_sidecar
from engine.recording.export import write_stream
from engine.recording.retention import Entry, choose
from engine.recording.retention import apply as retention_apply

from ..envelope import envelope
from ..errors import Conflict, Forbidden, InsufficientStorage, NotFound, Unavailable
from ..index import Query, RecordingIndex, columns_of
from ..settings import Settings

log = logging.getLogger("eadc.server")

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_CHUNK = 1 << 20
_MAX_FIGURES = 32    # PNGs kept, about 100 kB each
_MAX_ENVELOPES = 8   # decimated recordings kept, at most a few hundred kB each
_MAX_NOTES_BYTES = 64 * 1024
NOTES_SUFFIX = ".notes.json"
LIST_CAP = 1000      # rows of the unpaged GET /api/recordings, the newest first
_BATCH = 200         # rows read from the files per index transaction
_RACY_NS = 50_000_000   # a folder changed this recently may change again within its timestamp's tick


class RecordingService:
    """The folder of ``<run-id>.mcap`` files and which of them are being written."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.folder = Path(settings.recordings).expanduser().resolve()
        self._folder_str = str(self.folder)
        self._lock = threading.Lock()
        self._writers: dict[Path, str] = {}                 # file -> run id writing it
        self._summaries: dict[Path, tuple[tuple, dict]] = {}
        self._figures: OrderedDict[tuple, bytes] = OrderedDict()
        self._figure_lock = threading.Lock()               # matplotlib is not thread-safe
        self._envelopes: OrderedDict[tuple, dict] = OrderedDict()
        self._envelope_lock = threading.Lock()
        self.index: RecordingIndex | None = None
        self._sweep_lock = threading.Lock()
        self._folder_mtime: int | None = None   # of the folder at the last sweep; None: sweep next time
        self._stop = threading.Event()
        self._sweeper: threading.Thread | None = None

    def start(self, progress=None) -> None:
        """Make the folder, open its index and reconcile it with the files
        (a rebuild reports ``progress(done, total)``), then sweep in the
        background every ``index_sweep_s``."""
        self.folder.mkdir(parents=True, exist_ok=True)
        self.index = RecordingIndex(self.folder)
        self.sweep(progress=progress, startup=True)
        if self.settings.index_sweep_s > 0:
            self._sweeper = threading.Thread(target=self._sweep_every, name="eadc-index-sweep", daemon=True)
            self._sweeper.start()

    def close(self) -> None:
        self._stop.set()
        if self._sweeper is not None:
            self._sweeper.join(timeout=10)
        if self.index is not None:
            self.index.close()

    def _sweep_every(self) -> None:
        while not self._stop.wait(self.settings.index_sweep_s):
            try:
                self.sweep()
            except Exception:      # the next sweep tries again; a list still checks its rows
                log.exception("the sweep of the recordings index failed")

    # --- writing -------------------------------------------------------------
    def check_room(self) -> None:
        """Refuse a run the folder cannot take: ``InsufficientStorage``
        (507) below ``min_free_mb`` free, ``Unavailable`` (503) when a file
        cannot be created there.  Leaves nothing behind."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            free_mb = shutil.disk_usage(self.folder).free / 1e6
        except OSError as exc:
            raise Unavailable(f"the recordings folder {self.folder} cannot be used: {exc.strerror or exc}; "
                              "check the disk, or serve with another --recordings DIR") from None
        budget = self.settings.budget_mb
        if budget is not None and self.index is not None:
            held_mb = self.index.total_bytes() / 1e6
            if held_mb >= budget:
                raise InsufficientStorage(
                    f"the recordings folder {self.folder} holds {held_mb:,.0f} MB of recordings, its budget "
                    f"(--budget-mb) is {budget:g} MB: archive or delete old ones (POST /api/recordings/retention "
                    f'with {{"budget_mb": {budget * 0.8:g}, "action": "archive"}}, or eadc retention '
                    f"{self.folder} --budget-mb {budget * 0.8:g}), or serve with a larger --budget-mb")
        if free_mb < self.settings.min_free_mb:
            raise InsufficientStorage(
                f"the recordings folder {self.folder} has {free_mb:.0f} MB free, less than the "
                f"{self.settings.min_free_mb:g} MB a run may start with (--min-free-mb): delete or move "
                "old recordings (DELETE /api/recordings/{id}), or serve with another --recordings DIR")
        try:
            with tempfile.NamedTemporaryFile(dir=self.folder, prefix=".eadc-probe-") as probe:
                probe.write(b"\0")
                probe.flush()
        except OSError as exc:
            cls = InsufficientStorage if exc.errno in (errno.ENOSPC, errno.EDQUOT) else Unavailable
            raise cls(f"a run cannot be recorded: the recordings folder {self.folder} cannot be written "
                      f"({exc.strerror or exc}); check the mount and its permissions, or serve with "
                      "another --recordings DIR") from None

    def begin_writing(self, path: Path, run_id: str) -> None:
        with self._lock:
            self._writers[path.resolve()] = run_id

    def end_writing(self, path: Path) -> None:
        with self._lock:
            self._writers.pop(path.resolve(), None)
        if self.index is not None:
            try:
                self._reindex([path.resolve().stem])   # the run's final state, at once
            except Exception:     # a closed index (shutdown): the next start reads the file again
                log.exception("the recordings index did not take the end of %s", path.name)

    def writer_of(self, path: Path) -> str | None:
        """Id of the running run writing ``path``, if one is."""
        with self._lock:
            return self._writers.get(path)

    def discard(self, path: Path) -> None:
        """Remove what a run that never started left of its file (a 0-byte
        or header-only file of a start refused by the disk)."""
        try:
            path.unlink()
            self._summaries.pop(path.resolve(), None)
            if self.index is not None:
                self.index.remove([path.stem])
            log.warning("removed %s: its run did not start", path)
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("could not remove %s of a run that did not start: %s", path, exc)

    # --- reading -------------------------------------------------------------
    def path(self, rec_id: str) -> Path:
        """The file of recording ``rec_id``: a regular file of the folder."""
        if not _ID.match(rec_id):
            raise NotFound(f"no recording {rec_id[:80]!r}: ids are file names without .mcap "
                           "(GET /api/recordings lists them)")
        path = self.folder / f"{rec_id}.mcap"
        try:
            st = path.lstat()
        except OSError:
            raise NotFound(f"no recording {rec_id!r} in {self.folder} (GET /api/recordings lists them)") from None
        _check_regular(rec_id, st)
        return path

    def open(self, rec_id: str) -> tuple[BinaryIO, int]:
        """The file, opened for reading without following a link, and its
        size now: the download's snapshot.  Refused while it is written."""
        path = self.path(rec_id)
        self._refuse_writing(rec_id, path, "downloaded")
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise Forbidden(_LINK.format(rec_id=rec_id)) from None
            raise NotFound(f"recording {rec_id} cannot be opened: {exc.strerror}") from None
        f = os.fdopen(fd, "rb")
        st = os.fstat(f.fileno())
        try:
            _check_regular(rec_id, st)
        except Forbidden:
            f.close()
            raise
        return f, st.st_size

    # --- the index -----------------------------------------------------------
    def list(self) -> list[dict]:
        """The newest ``LIST_CAP`` recordings, newest first (the unpaged list)."""
        return self.page(Query(limit=LIST_CAP))["items"]

    def page(self, query: Query) -> dict:
        """One page of the index: ``items``, ``total`` matching, ``next_cursor``
        and ``facets`` (the values each filter can take).  Raises
        ``server.index.IndexQueryError`` for a bad sort, cursor or time."""
        self._sweep_if_folder_changed()
        for _ in range(3):
            items, total, cursor = self.index.page(query)
            stale = [r["id"] for r in items if self._signatures(r["id"]) != (r["_sig"], r["_notes_sig"])]
            if not stale:
                break
            self._reindex(stale)     # changed since the last sweep: never answered as it was
        with self._lock:
            writing = {p.name[:-5] for p in self._writers}
        return {"items": [self._shown(r, writing) for r in items], "total": total, "next_cursor": cursor,
                "facets": self.index.facets()}

    @staticmethod
    def _shown(row: dict, writing: set[str]) -> dict:
        out = {k: v for k, v in row.items() if not k.startswith("_")}
        if row["id"] in writing:
            out["state"] = "running"
        return out

    def _signatures(self, rec_id: str) -> tuple[str | None, str]:
        """(signature of the file or None when it is gone, of its notes or "")."""
        base = os.path.join(self._folder_str, rec_id)      # os.path: a page checks 100 of them
        try:
            sig = _sig(os.lstat(base + ".mcap"))
        except OSError:
            sig = None
        try:
            notes = _sig(os.lstat(base + NOTES_SUFFIX))
        except OSError:
            notes = ""
        return sig, notes

    def _sweep_if_folder_changed(self) -> None:
        try:
            mtime = os.stat(self.folder).st_mtime_ns
        except OSError:
            return
        if mtime != self._folder_mtime:
            self.sweep()

    def sweep(self, progress=None, startup: bool = False) -> None:
        """Reconcile the index with the folder: drop the rows of files gone,
        read the files new or changed (``progress(done, total)`` as it goes).
        At ``startup`` the rows a killed server left ``running`` are read
        again too."""
        with self._sweep_lock:
            started = time.time_ns()
            mtime = os.stat(self.folder).st_mtime_ns
            files: dict[str, tuple[str, str]] = {}
            notes: dict[str, str] = {}
            with os.scandir(self.folder) as entries:
                for e in entries:
                    name = e.name
                    if name.startswith("."):
                        continue
                    try:
                        if name.endswith(".mcap"):
                            files[name[:-5]] = _sig(e.stat(follow_symlinks=False))
                        elif name.endswith(NOTES_SUFFIX):
                            notes[name[:-len(NOTES_SUFFIX)]] = _sig(e.stat(follow_symlinks=False))
                    except OSError:        # gone between the listing and its stat
                        continue
            known = self.index.signatures()
            gone = [i for i in known if i not in files]
            stale = [i for i, sig in files.items()
                     if known.get(i, (None, None, None))[:2] != (sig, notes.get(i, ""))
                     or (startup and known[i][2] == "running")]
            self.index.remove(gone)
            if progress is not None and stale:
                progress(0, len(stale))
            for at in range(0, len(stale), _BATCH):
                self._index_rows(stale[at:at + _BATCH])
                if progress is not None:
                    progress(min(at + _BATCH, len(stale)), len(stale))
            # a folder changed within a timestamp tick of now may change again unseen: sweep next time
            self._folder_mtime = mtime if started - mtime > _RACY_NS else None

    def _reindex(self, ids: list[str]) -> None:
        with self._sweep_lock:
            self._index_rows(ids)

    def _index_rows(self, ids: list[str]) -> None:
        """Read the files of ``ids`` again and store (or drop) their rows."""
        rows, gone = [], []
        for rec_id in ids:
            path = self.folder / f"{rec_id}.mcap"
            try:
                st = path.lstat()
            except OSError:
                gone.append(rec_id)
                continue
            rows.append(self._row(path, st))
        self.index.remove(gone)
        self.index.put(rows)

    def _row(self, path: Path, st: os.stat_result) -> dict:
        """The index columns of one file, read now (the notes before the file:
        a change in between leaves a signature that no longer matches)."""
        rec_id = path.name[:-5]
        try:
            notes_sig = _sig(os.lstat(self.notes_path(rec_id)))
        except OSError:
            notes_sig = ""
        try:
            notes = _read_notes(self.notes_path(rec_id), rec_id)["text"] or None
        except (Forbidden, Conflict):
            notes = None        # GET .../notes says what is wrong with the file
        s = _file_summary(path, st)
        row = {k: v for k, v in s.items() if k not in ("config", "info")}
        if self.writer_of(path):
            row["state"] = "running"
        cfg = s.get("config")
        config_hash = None
        if cfg and isinstance(cfg.get("rig"), dict) and "seed" in cfg["rig"]:
            config_hash = sample_key(cfg, cfg["rig"]["seed"], (s.get("info") or {}).get("version"))
        return columns_of(row, _sig(st), notes_sig, notes, config_hash)

    def detail(self, rec_id: str) -> dict:
        path = self.path(rec_id)
        s = self._summary(path)
        if s is None:
            raise NotFound(f"recording {rec_id} is gone")
        out = self._present(s, detail=True)
        has_ns = bool((s.get("info") or {}).get("substructure"))
        out["figures"] = list(report.figures_for(s.get("config") or {}, has_ns)) if "config" in s else []
        return out

    def delete(self, rec_id: str) -> None:
        """Delete the file and its notes (refused while it is written)."""
        path = self.path(rec_id)
        self._refuse_writing(rec_id, path, "deleted")
        path.unlink()
        self.notes_path(rec_id).unlink(missing_ok=True)
        self._summaries.pop(path, None)
        self.index.remove([rec_id])
        with self._figure_lock:
            for key in [k for k in self._figures if k[0] == path]:
                del self._figures[key]

    def figure(self, rec_id: str, name: str) -> bytes:
        """PNG bytes of one report figure (``engine.report.render_figure``),
        the last few cached by file, modification time and figure."""
        path = self.path(rec_id)
        if name not in report.FIGURES:
            raise NotFound(f"no report figure {name[:80]!r}; allowed: {', '.join(report.FIGURES)}")
        self._refuse_writing(rec_id, path, "drawn")   # figures read every m-th step: any length
        self._refuse_unreadable(rec_id, path, "drawn")
        key = (path, path.stat().st_mtime_ns, name)
        with self._figure_lock:
            png = self._figures.get(key)
            if png is None:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RecordingWarning)   # the title and a header say it
                        png = report.render_figure(path, name)
                except RecordingError as exc:
                    raise Conflict(f"recording {rec_id} cannot be read: {exc}") from None
                except KeyError as exc:  # a figure that does not apply to this run
                    raise NotFound(exc.args[0]) from None
                self._figures[key] = png
                while len(self._figures) > _MAX_FIGURES:
                    self._figures.popitem(last=False)
        return png

    def signals(self, rec_id: str, points: int) -> dict:
        """The recording decimated to at most ``points`` values per signal
        (``server.envelope.envelope``), the last few cached by file and
        size.  Refused while the file is written, or when it holds no
        readable step; a cut or damaged file is served from its readable
        chunks, with a ``warning`` that says what is lost."""
        path = self.path(rec_id)
        self._refuse_writing(rec_id, path, "plotted")
        self._refuse_unreadable(rec_id, path, "plotted")
        st = path.stat()
        key = (path, st.st_mtime_ns, st.st_size, points)
        with self._envelope_lock:
            out = self._envelopes.get(key)
            if out is None:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RecordingWarning)   # a cut file: its chunks
                        out = {"id": rec_id, **envelope(path, points)}   # chunk by chunk: any length
                except RecordingError as exc:
                    raise Conflict(f"recording {rec_id} cannot be read: {exc}") from None
                self._envelopes[key] = out
                while len(self._envelopes) > _MAX_ENVELOPES:
                    self._envelopes.popitem(last=False)
            self._envelopes.move_to_end(key)
        return out

    # --- retention -----------------------------------------------------------
    def retention(self, older_than_days: float | None, budget_mb: float | None, action: str,
                  dry_run: bool) -> dict:
        """Archive (into ``Settings.archive``, default ``<folder>/archive``) or
        delete the recordings older than ``older_than_days`` and/or the
        oldest beyond ``budget_mb``; never one being written."""
        with self._lock:
            writing = frozenset(p.name[:-5] for p in self._writers)
        with self._sweep_lock:
            entries = [Entry(i, s, b) for i, s, b in self.index.ages()]
            chosen = choose(entries, older_than_days, budget_mb, keep=writing)
            archive = Path(self.settings.archive or self.folder / "archive").expanduser()
            done = [] if dry_run else retention_apply(self.folder, chosen, action, archive)
            self.index.remove(done)
        for rec_id in done:
            self._summaries.pop(self.folder / f"{rec_id}.mcap", None)
        freed = sum(e.size_bytes for e in chosen if dry_run or e.id in set(done))
        return {"action": action, "dry_run": dry_run, "ids": [e.id for e in chosen] if dry_run else done,
                "freed_bytes": freed, "archive": str(archive) if action == "archive" else None,
                "held_bytes": self.index.total_bytes()}

    # --- export --------------------------------------------------------------
    def export(self, rec_id: str, fmt: str, channels: list[str] | None, every: int,
               t_from: float | None, t_to: float | None) -> Iterator[bytes]:
        """The recording in ``fmt`` (``engine.recording.export.FORMATS``, or
        ``json``: the CSV's sidecar), as pieces of bytes made while the file
        is read chunk by chunk, in a thread of its own: Parquet and CSV
        flow out as they are written (at most ``_PIPE_PIECES`` pieces wait);
        MATLAB and HDF5 need to seek, so they are written to a temporary
        file of the folder first, then sent and removed.  Refused while the
        file is written; a request it cannot take is ``ExportError``."""
        path = self.readable(rec_id, "exported")
        if fmt != "json":
            export_check(fmt, every, t_from, t_to)
        pipe = _Pipe()

        def work():
            try:
                if fmt == "json":
                    pipe.write(json.dumps(export_sidecar(path, channels), allow_nan=False).encode())
                elif fmt in ("parquet", "csv"):
                    write_stream(path, pipe, fmt, channels, every, t_from, t_to)
                else:
                    fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".eadc-export-{rec_id}-")
                    os.close(fd)
                    try:
                        export_file(path, tmp, fmt, channels, every, t_from, t_to)
                        with open(tmp, "rb") as f:
                            while data := f.read(_CHUNK):
                                pipe.write(data)
                    finally:
                        Path(tmp).unlink(missing_ok=True)
                pipe.finish()
            except BaseException as exc:       # the client has the bytes so far; the log says why it ends
                pipe.finish(exc)
                if not isinstance(exc, _Gone):
                    log.error("export of %s to %s failed: %s", rec_id, fmt, exc)

        # the first piece (or error) before answering: a bad --channels is a 422, not a cut body
        first = pipe.start(work)
        return pipe.pieces(first)

    # --- notes ---------------------------------------------------------------
    def notes_path(self, rec_id: str) -> Path:
        return self.folder / f"{rec_id}{NOTES_SUFFIX}"

    def notes(self, rec_id: str) -> dict:
        """``{"text", "updated_at"}`` of a recording's notes (empty: none
        written).  A notes file that is a link, too large or not notes is
        refused, saying how to fix it."""
        self.path(rec_id)
        return _read_notes(self.notes_path(rec_id), rec_id)

    def save_notes(self, rec_id: str, text: str) -> dict:
        """Write the notes whole: a temporary file of the folder renamed over
        the old notes, so a reader sees the old notes or the new, never half."""
        self.path(rec_id)
        out = {"text": text, "updated_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        target = self.notes_path(rec_id)
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".eadc-notes-")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(out, f, ensure_ascii=False)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)        # a link at the target is replaced, never followed
        except OSError as exc:
            Path(tmp).unlink(missing_ok=True)
            cls = InsufficientStorage if exc.errno in (errno.ENOSPC, errno.EDQUOT) else Unavailable
            raise cls(f"the notes of {rec_id} cannot be written to {target} ({exc.strerror or exc}); "
                      "the recording itself is untouched") from None
        try:
            self.index.set_notes(rec_id, text or None, _sig(os.lstat(target)))
        except OSError:
            pass            # replaced meanwhile: the next list reads them again
        return out

    def readable(self, rec_id: str, what: str) -> Path:
        """The file of a finished recording with steps to read, or
        ``Conflict`` (unreadable, or damaged or cut before its first step)."""
        path = self.path(rec_id)
        self._refuse_writing(rec_id, path, what)
        self._refuse_unreadable(rec_id, path, what)
        return path

    def warning(self, rec_id: str) -> str | None:
        """What a reader of a cut or damaged recording must know: which
        steps were read and which are lost (None: an intact file)."""
        s = self._summary(self.path(rec_id)) or {}
        if s.get("state") == "unreadable" or s.get("complete"):
            return None
        return s.get("recovered_note") or None

    def _refuse_unreadable(self, rec_id: str, path: Path, what: str) -> None:
        s = self._summary(path)
        if s is None:
            raise NotFound(f"recording {rec_id} is gone")
        if s["state"] == "unreadable":
            raise Conflict(f"recording {rec_id} cannot be {what}: {s.get('error')}")
        if not s.get("n_steps"):
            raise Conflict(f"recording {rec_id} cannot be {what}: it has no readable step "
                           f"({s.get('recovered_note') or 'the file holds none'})")

    def refuse_too_large(self, rec_id: str, path: Path, what: str) -> None:
        """Decoding a whole recording (identifying a rig for a rehearsal)
        holds every step in memory: a server that runs for weeks refuses one
        that would take more than ``--max-read-mb`` rather than risk the
        memory of the runs it serves.  Report figures, the compare view and
        replays read chunk by chunk and need no such limit."""
        info = self._summary(path)
        need = (info or {}).get("_signal_bytes") or 0
        limit = self.settings.max_read_mb
        if need > limit * 1e6:
            raise Conflict(f"recording {rec_id} cannot be {what} by this server: its {info['n_steps']:,} steps "
                           f"decode to {need / 1e6:,.1f} MB, above its --max-read-mb {limit:g}; download it "
                           f"(GET /api/recordings/{rec_id}/mcap) and use `eadc rehearse` on it, "
                           "or restart the server with a larger --max-read-mb")

    def _refuse_writing(self, rec_id: str, path: Path, what: str) -> None:
        writer = self.writer_of(path)
        if writer:
            raise Conflict(f"recording {rec_id} is being written by run {writer}, which is running, so it "
                           f"cannot be {what} yet: wait until the run has ended (GET /api/runs/{writer}), "
                           f"or stop it with POST /api/runs/{writer}/stop")

    def _summary(self, path: Path, st: os.stat_result | None = None) -> dict | None:
        if st is None:
            try:
                st = path.lstat()
            except FileNotFoundError:
                return None
        key = (st.st_mtime_ns, st.st_size, st.st_mode)
        cached = self._summaries.get(path)
        if cached is not None and cached[0] == key:
            return cached[1]
        out = _file_summary(path, st)
        self._summaries[path] = (key, out)
        return out

    def _present(self, s: dict, detail: bool = False) -> dict:
        out = {k: v for k, v in s.items() if not k.startswith("_")}
        if not detail:
            out.pop("config", None)
            out.pop("info", None)
        try:
            out["notes"] = _read_notes(self.notes_path(s["id"]), s["id"])["text"] or None
        except (Forbidden, Conflict):
            out["notes"] = None       # GET .../notes says what is wrong with the file
        if self.writer_of(self.folder / f"{s['id']}.mcap"):
            out["state"] = out["verdict"] = "running"
        return out


class IndexProgress:
    """Reading files into the index at start: a line on the console and in
    the log at most once a second, and one when done, with the time taken."""

    def __init__(self, folder: Path, every_s: float = 1.0):
        self.folder, self.every_s = folder, every_s
        self._t0 = self._last = None

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = self._last = now
            self._say(f"indexing the recordings folder {self.folder}: {total:,} files to read")
            return
        if done < total and now - self._last < self.every_s:
            return
        self._last = now
        took = now - self._t0
        if done < total:
            self._say(f"indexing the recordings folder: {done:,} of {total:,} files ({done / total:.0%}), {took:.1f} s")
        else:
            self._say(f"indexed the recordings folder: {total:,} files read in {took:.1f} s")

    @staticmethod
    def _say(line: str) -> None:
        print(line, flush=True)
        log.info(line)


_LINK = ("recording {rec_id} is a symbolic link, and only regular files of the recordings folder are "
         "served: replace the link with a copy of the file")


def _sig(st: os.stat_result) -> str:
    """What says a file is the one a row was read from."""
    return f"{st.st_mtime_ns}:{st.st_size}:{st.st_ino}:{st.st_mode}"


def _check_regular(rec_id: str, st: os.stat_result) -> None:
    if stat.S_ISLNK(st.st_mode):
        raise Forbidden(_LINK.format(rec_id=rec_id))
    if not stat.S_ISREG(st.st_mode):
        raise Forbidden(f"recording {rec_id} is not a regular file, and only regular files of the "
                        "recordings folder are served")


def _file_summary(path: Path, st: os.stat_result) -> dict:
    """The summary of one entry of the folder, JSON-able (never cached)."""
    if not stat.S_ISREG(st.st_mode):
        what = "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a regular file"
        return {"id": path.stem, "state": "unreadable", "size_bytes": 0, "_start_ns": st.st_mtime_ns,
                "error": f"{path.name} is {what}: only regular files of the recordings folder are served"}
    return jsonable(_read_summary(path, st))


def _read_summary(path: Path, st: os.stat_result) -> dict:
    try:
        s = summary(path)
    except (RecordingError, OSError) as exc:
        return {"id": path.stem, "state": "unreadable", "error": str(exc), "size_bytes": st.st_size,
                "_start_ns": st.st_mtime_ns}
    cfg = s.get("config") or {}
    info = s.get("info") or {}
    dt = cfg.get("dt")
    metrics = dict(s.get("metrics") or {})
    verdict, cause = metrics.pop("verdict", None), metrics.pop("cause", None)   # engine.run: in the end record
    return {
        "id": path.stem, "run_id": s["run_id"], "preset": s.get("preset") or None,
        "start_time": s.get("start_time"), "state": s["state"], "reason": s.get("reason"),
        "verdict": verdict or s["state"], "cause": cause,
        "duration_s": s["n_steps"] * dt if dt else None, "n_steps": s["n_steps"],
        "metrics_start": cfg.get("metrics_start"),
        "n_events": s["n_events"], "mode": cfg.get("mode"), "dt": dt,
        "rig": (cfg.get("rig") or {}).get("kind"), "compensator": (cfg.get("compensator") or {}).get("kind"),
        "alpha": (cfg.get("compensator") or {}).get("alpha"), "inverse": (cfg.get("compensator") or {}).get("inverse"),
        "feedback": (cfg.get("compensator") or {}).get("feedback"), "excitation": info.get("excitation"),
        "metrics": metrics, "complete": s["complete"],
        "size_bytes": s["size_bytes"], "recovered_note": s.get("recovered_note"),
        "first_bad_step": s.get("first_bad_step"), "end_state": s.get("end_state"),
        "damage": s.get("damage") or [], "config": cfg, "info": info, "_start_ns": s.get("start_ns") or 0,
        "_signal_bytes": s["signal_bytes"],
    }


def _read_notes(path: Path, rec_id: str) -> dict:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return {"text": "", "updated_at": None}
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise Forbidden(f"the notes of {rec_id} ({path.name}) are a symbolic link, never read: replace "
                            "it with a regular file, or save new notes") from None
        raise Conflict(f"the notes of {rec_id} cannot be read ({exc.strerror})") from None
    with os.fdopen(fd, "rb") as f:
        data = f.read(_MAX_NOTES_BYTES + 1)
    try:
        if len(data) > _MAX_NOTES_BYTES:
            raise ValueError(f"larger than {_MAX_NOTES_BYTES} bytes")
        notes = json.loads(data)
        if not isinstance(notes, dict) or not isinstance(notes.get("text"), str):
            raise ValueError('not {"text": "...", "updated_at": "..."}')
    except (ValueError, UnicodeDecodeError) as exc:
        raise Conflict(f"the notes file {path.name} of {rec_id} is not notes ({exc}): fix it, delete it, or "
                       "save new notes over it") from None
    return {"text": notes["text"], "updated_at": notes.get("updated_at")}


class _Gone(Exception):
    """The client of an export went away."""


_PIPE_PIECES = 16


class _Pipe(io.RawIOBase):
    """A file-like ``write`` in the exporting thread, pieces of bytes out of
    ``pieces`` in the answering one: a bounded queue, so an export runs no
    faster than its client reads, and stops when the client goes."""

    def __init__(self):
        import queue

        super().__init__()
        self.q: "queue.Queue" = queue.Queue(_PIPE_PIECES)
        self.gone = threading.Event()
        self.buf = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        self.buf += data
        if len(self.buf) >= _CHUNK:
            self._put(bytes(self.buf))
            self.buf.clear()
        return len(data)

    def flush(self) -> None:
        pass

    def _put(self, item) -> None:
        import queue

        while not self.gone.is_set():
            try:
                self.q.put(item, timeout=0.5)
                return
            except queue.Full:
                continue
        raise _Gone()

    def finish(self, exc: BaseException | None = None) -> None:
        try:
            if self.buf and exc is None:
                self._put(bytes(self.buf))
            self._put(exc if exc is not None else None)
        except _Gone:
            pass

    def start(self, work) -> object:
        threading.Thread(target=work, name="eadc-export", daemon=True).start()
        first = self.q.get()
        if isinstance(first, ExportError):
            raise first
        if isinstance(first, RecordingError):
            raise Conflict(f"the recording cannot be exported: {first}") from None
        if isinstance(first, BaseException):
            raise first
        return first

    def pieces(self, first) -> Iterator[bytes]:
        try:
            item = first
            while item is not None:
                if isinstance(item, BaseException):
                    return            # cut short: the log says why
                yield item
                item = self.q.get()
        finally:
            self.gone.set()


def chunks(f: BinaryIO, size: int) -> Iterator[bytes]:
    """The first ``size`` bytes of ``f`` in pieces; closes ``f``.  A file
    that shrank meanwhile ends early (the client sees a short body)."""
    try:
        left = size
        while left > 0:
            data = f.read(min(_CHUNK, left))
            if not data:
                return
            left -= len(data)
            yield data
    finally:
        f.close()
