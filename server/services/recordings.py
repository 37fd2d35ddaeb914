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
"""
from __future__ import annotations

import errno
import json
import logging
import os
import re
import shutil
import stat
import tempfile
import threading
import warnings
from collections import OrderedDict
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO, Iterator

from engine import report
from engine.jsonable import jsonable
from engine.recording import RecordingError, RecordingWarning, summary

from ..envelope import envelope
from ..errors import Conflict, Forbidden, InsufficientStorage, NotFound, Unavailable
from ..settings import Settings

log = logging.getLogger("eadc.server")

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_CHUNK = 1 << 20
_MAX_FIGURES = 32    # PNGs kept, about 100 kB each
_MAX_ENVELOPES = 8   # decimated recordings kept, at most a few hundred kB each
_MAX_NOTES_BYTES = 64 * 1024
NOTES_SUFFIX = ".notes.json"


class RecordingService:
    """The folder of ``<run-id>.mcap`` files and which of them are being written."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.folder = Path(settings.recordings).expanduser().resolve()
        self._lock = threading.Lock()
        self._writers: dict[Path, str] = {}                 # file -> run id writing it
        self._summaries: dict[Path, tuple[tuple, dict]] = {}
        self._figures: OrderedDict[tuple, bytes] = OrderedDict()
        self._figure_lock = threading.Lock()               # matplotlib is not thread-safe
        self._envelopes: OrderedDict[tuple, dict] = OrderedDict()
        self._envelope_lock = threading.Lock()

    def start(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)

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

    def list(self) -> list[dict]:
        """Every ``.mcap`` of the folder, newest first, read from the files."""
        paths = sorted(p for p in self.folder.glob("*.mcap"))
        out = [self._summary(p) for p in paths]
        for gone in set(self._summaries) - set(paths):
            self._summaries.pop(gone, None)
        out = [s for s in out if s is not None]
        out.sort(key=lambda s: s.get("_start_ns") or 0, reverse=True)
        return [self._present(s) for s in out]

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

    def _summary(self, path: Path) -> dict | None:
        try:
            st = path.lstat()
        except FileNotFoundError:
            return None
        key = (st.st_mtime_ns, st.st_size, st.st_mode)
        cached = self._summaries.get(path)
        if cached is not None and cached[0] == key:
            return cached[1]
        if not stat.S_ISREG(st.st_mode):
            what = "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a regular file"
            out = {"id": path.stem, "state": "unreadable", "size_bytes": 0, "_start_ns": st.st_mtime_ns,
                   "error": f"{path.name} is {what}: only regular files of the recordings folder are served"}
        else:
            out = _read_summary(path, st)
        out = jsonable(out)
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
            out["state"] = "running"
        return out


_LINK = ("recording {rec_id} is a symbolic link, and only regular files of the recordings folder are "
         "served: replace the link with a copy of the file")


def _check_regular(rec_id: str, st: os.stat_result) -> None:
    if stat.S_ISLNK(st.st_mode):
        raise Forbidden(_LINK.format(rec_id=rec_id))
    if not stat.S_ISREG(st.st_mode):
        raise Forbidden(f"recording {rec_id} is not a regular file, and only regular files of the "
                        "recordings folder are served")


def _read_summary(path: Path, st: os.stat_result) -> dict:
    try:
        s = summary(path)
    except (RecordingError, OSError) as exc:
        return {"id": path.stem, "state": "unreadable", "error": str(exc), "size_bytes": st.st_size,
                "_start_ns": st.st_mtime_ns}
    cfg = s.get("config") or {}
    info = s.get("info") or {}
    dt = cfg.get("dt")
    return {
        "id": path.stem, "run_id": s["run_id"], "preset": s.get("preset") or None,
        "start_time": s.get("start_time"), "state": s["state"], "reason": s.get("reason"),
        "duration_s": s["n_steps"] * dt if dt else None, "n_steps": s["n_steps"],
        "n_events": s["n_events"], "mode": cfg.get("mode"), "dt": dt,
        "rig": (cfg.get("rig") or {}).get("kind"), "compensator": (cfg.get("compensator") or {}).get("kind"),
        "alpha": (cfg.get("compensator") or {}).get("alpha"), "inverse": (cfg.get("compensator") or {}).get("inverse"),
        "feedback": (cfg.get("compensator") or {}).get("feedback"), "excitation": info.get("excitation"),
        "metrics": s.get("metrics") or {}, "complete": s["complete"],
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
