"""Retention of a recordings folder: which recordings to archive or delete
(older than N days, or the oldest beyond a size budget), and doing it with
their notes (``<id>.notes.json``).  A recording being written is never
chosen: the server names its own; the command line (no server to ask)
leaves alone any file without its end record modified within
``BUSY_S`` (a run may be writing it).

``eadc retention DIR ...`` and ``POST /api/recordings/retention``.
"""
from __future__ import annotations

import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from .layout import RecordingError, RecordingWarning
from .reader import summary

BUSY_S = 600.0
NOTES_SUFFIX = ".notes.json"
ACTIONS = ("archive", "delete")


@dataclass(frozen=True)
class Entry:
    """One recording of the folder, as retention sees it."""
    id: str
    start_ns: int
    size_bytes: int


def choose(entries: list[Entry], older_than_days: float | None = None, budget_mb: float | None = None,
           now_ns: int | None = None, keep: frozenset[str] = frozenset()) -> list[Entry]:
    """The recordings to remove, oldest first: those started more than
    ``older_than_days`` ago, then the oldest of the rest until the folder
    holds at most ``budget_mb`` (MB of recordings).  ``keep`` (the ones
    being written) is never chosen, nor counted against the budget's
    removals."""
    if older_than_days is None and budget_mb is None:
        raise ValueError("retention: give older_than_days, budget_mb or both")
    now_ns = time.time_ns() if now_ns is None else now_ns
    oldest_first = sorted(entries, key=lambda e: (e.start_ns, e.id))
    out, chosen = [], set()
    if older_than_days is not None:
        limit = now_ns - older_than_days * 86_400e9
        for e in oldest_first:
            if e.id not in keep and e.start_ns < limit:
                out.append(e)
                chosen.add(e.id)
    if budget_mb is not None:
        total = sum(e.size_bytes for e in entries if e.id not in chosen)
        for e in oldest_first:
            if total <= budget_mb * 1e6:
                break
            if e.id in keep or e.id in chosen:
                continue
            out.append(e)
            chosen.add(e.id)
            total -= e.size_bytes
    return sorted(out, key=lambda e: (e.start_ns, e.id))


def apply(folder: Path, chosen: list[Entry], action: str, archive: Path | None = None) -> list[str]:
    """Archive (move into ``archive``, with the notes) or delete the chosen
    recordings; returns the ids done.  A file gone meanwhile is skipped; a
    name taken in the archive is refused before anything moves."""
    if action not in ACTIONS:
        raise ValueError(f"retention: action {action!r}: allowed {', '.join(ACTIONS)}")
    folder = Path(folder)
    if action == "archive":
        if archive is None:
            raise ValueError("retention: archive needs the folder to move the recordings into")
        archive = Path(archive)
        archive.mkdir(parents=True, exist_ok=True)
        taken = [e.id for e in chosen if (archive / f"{e.id}.mcap").exists()]
        if taken:
            raise FileExistsError(f"the archive {archive} holds {', '.join(taken[:5])} already: move those "
                                  "away first; nothing was archived")
    done = []
    for e in chosen:
        path = folder / f"{e.id}.mcap"
        notes = folder / f"{e.id}{NOTES_SUFFIX}"
        if not path.is_file() or path.is_symlink():
            continue
        if action == "delete":
            path.unlink()
            notes.unlink(missing_ok=True)
        else:
            shutil.move(path, archive / path.name)        # a rename on the same disk
            if notes.exists():
                shutil.move(notes, archive / notes.name)
        done.append(e.id)
    return done


def scan(folder: Path, busy_s: float = BUSY_S) -> tuple[list[Entry], list[str]]:
    """(entries, ids left alone as maybe being written) of a folder, read
    from the files: for the command line, which has no index to ask."""
    entries, busy = [], []
    now = time.time()
    for path in sorted(Path(folder).glob("*.mcap")):
        if not path.is_file() or path.is_symlink():
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RecordingWarning)
                s = summary(path)
        except (RecordingError, OSError):
            st = path.stat()
            entries.append(Entry(path.stem, st.st_mtime_ns, st.st_size))   # unreadable: by its file's time
            continue
        if not s["complete"] and now - path.stat().st_mtime < busy_s:
            busy.append(path.stem)
            continue
        entries.append(Entry(path.stem, s["start_ns"], s["size_bytes"]))
    return entries, busy
