"""The recordings index: one SQLite row per recording of the folder, so a
list, a page, a sort and a filter read a small database instead of opening
every file.

The MCAP files stay the single source of truth.  Each row keeps the
signature (``st_mtime_ns:st_size:st_ino:st_mode``) of the file it was read
from, and of its notes file, so whoever reconciles the index with the
folder (``server.services.recordings``) can tell a row that still says what
the file says from one that does not; a row never outlives the evidence
that made it.  The database lives beside the files as ``.eadc-index.sqlite3``
(a process killed at any point leaves the last committed transaction),
and is made anew, empty, when it is missing, is not a SQLite
database, fails its integrity check or has another ``SCHEMA_VERSION``; the
caller then fills it from the files.

The list reads a copy of the database in memory (loaded at start through
SQLite's backup API); each change is made there at once, and in the file
by a writer thread of the index (several changes pending go in one
transaction).  When the
file cannot be written (a full disk, a read-only mount) the list stays
right, the log says so, and the next start reconciles the file again.

Stdlib ``sqlite3`` only, used under a lock by the threads of the server's
thread pool and its sweeper (never the event loop).
"""
from __future__ import annotations

import base64
import json
import logging
import sqlite3
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable

log = logging.getLogger("eadc.server")

INDEX_NAME = ".eadc-index.sqlite3"
SCHEMA_VERSION = 3
"""Of the table below (``PRAGMA user_version``); another one is rebuilt."""

# column -> SQLite type of the table the queries scan; the whole listed summary of each row is
# kept apart, as JSON in the table "summaries", so that a scan reads narrow rows only
COLUMNS = {
    "id": "TEXT PRIMARY KEY", "sig": "TEXT NOT NULL", "notes_sig": "TEXT NOT NULL",
    "run_id": "TEXT", "preset": "TEXT", "rig": "TEXT", "compensator": "TEXT", "mode": "TEXT",
    "state": "TEXT NOT NULL", "reason": "TEXT", "start_ns": "INTEGER", "duration_s": "REAL",
    "n_steps": "INTEGER", "size_bytes": "INTEGER", "nrms_pct": "REAL", "delay_ms": "REAL",
    "peak_pct": "REAL", "tau_hat": "REAL", "k_hat": "REAL", "notes": "TEXT", "config_hash": "TEXT",
    "row": "TEXT NOT NULL",
}
METRIC_COLUMNS = ("nrms_pct", "delay_ms", "peak_pct", "tau_hat", "k_hat")
SORTS = {   # the sort names of GET /api/recordings -> column
    "start": "start_ns", "id": "id", "preset": "preset", "rig": "rig", "compensator": "compensator",
    "state": "state", "duration": "duration_s", "steps": "n_steps", "size": "size_bytes",
    **{m: m for m in METRIC_COLUMNS},
}
FILTERS = ("preset", "rig", "compensator", "state", "mode")
FACETS = FILTERS


class IndexQueryError(ValueError):
    """A sort, cursor or time bound the index cannot take; the message says
    which and what is allowed.  ``key`` names the query parameter."""

    def __init__(self, key: str, value: Any, message: str):
        super().__init__(message)
        self.key, self.value = key, value


@dataclass(frozen=True)
class Query:
    """One page asked of the index: ``sort`` a name of ``SORTS``, ``-`` in
    front for descending; ``since``/``until`` in ns since the epoch."""
    limit: int = 50
    cursor: str | None = None
    sort: str = "-start"
    preset: str | None = None
    rig: str | None = None
    compensator: str | None = None
    state: str | None = None
    mode: str | None = None
    since_ns: int | None = None
    until_ns: int | None = None
    q: str | None = None


def parse_time(key: str, text: str | None) -> int | None:
    """An ISO 8601 date or date-time (UTC unless it says otherwise) as ns."""
    if text is None or text == "":
        return None
    try:
        t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise IndexQueryError(key, text, f"{key}={text!r} is not an ISO 8601 date or time: give e.g. "
                              "2026-03-01 or 2026-03-01T14:30:00Z") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return int(t.timestamp() * 1e9)


def _transaction(conn: sqlite3.Connection, work) -> None:
    conn.execute("BEGIN IMMEDIATE")
    try:
        work(conn)
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


def columns_of(row: dict, sig: str, notes_sig: str, notes: str | None, config_hash: str | None) -> dict:
    """The index columns of a listed summary (``row``, JSON-able)."""
    metrics = row.get("metrics") or {}
    out = {k: row.get(k) for k in ("id", "run_id", "preset", "rig", "compensator", "mode", "state", "reason",
                                    "duration_s", "n_steps", "size_bytes")}
    out.update(sig=sig, notes_sig=notes_sig, start_ns=row.get("_start_ns") or 0, notes=notes,
               config_hash=config_hash, row=json.dumps({k: v for k, v in row.items() if not k.startswith("_")},
                                                       separators=(",", ":")))
    for m in METRIC_COLUMNS:
        v = metrics.get(m)
        out[m] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    return out


class RecordingIndex:
    """The SQLite index of one recordings folder (see the module docstring).

    The rows are read from a copy in memory; every change goes to it and,
    soon after, to the database file in one transaction of a connection
    opened for it alone.  So no file of the folder stays open
    (the folder can be remounted read-only under a running server), a full
    disk loses only the file's copy of a change (the next start reconciles
    it with the files: a row of the file carries the signatures it was read
    from), and the list is right all along."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / INDEX_NAME
        self._lock = threading.Lock()
        self.rebuilt: str | None = None    # why the database was made anew at open, if it was
        self._disk_failing: str | None = None
        self._facets: dict | None = None   # kept until the next change
        self._mem = sqlite3.connect(":memory:", check_same_thread=False, isolation_level=None)
        self._open()
        self._pending: list[Callable[[sqlite3.Connection], None]] = []
        self._closing = False
        self._wake = threading.Condition(self._lock)
        self._writer = threading.Thread(target=self._persist, name="eadc-index-writer", daemon=True)
        self._writer.start()

    # --- opening -----------------------------------------------------------
    def _open(self) -> None:
        why = None
        if not self.path.exists():
            why = "there was none"
        else:
            try:
                disk = self._connect()
                try:
                    version = disk.execute("PRAGMA user_version").fetchone()[0]
                    ok = disk.execute("PRAGMA quick_check").fetchone()[0]
                    if ok != "ok":
                        why = f"it is damaged ({ok})"
                    elif version != SCHEMA_VERSION:
                        why = f"it has schema {version}, this eadc-lab writes {SCHEMA_VERSION}"
                    else:
                        disk.backup(self._mem)
                        return
                finally:
                    disk.close()
            except sqlite3.DatabaseError as exc:
                why = f"it is not a readable SQLite database ({exc})"
        if self.path.exists():
            log.warning("recordings index %s: %s; rebuilding it from the files", self.path, why)
        self.rebuilt = why
        self._create(self._mem)
        try:
            for suffix in ("", "-journal", "-wal", "-shm"):
                Path(f"{self.path}{suffix}").unlink(missing_ok=True)
            disk = self._connect()
            try:
                self._create(disk)
            finally:
                disk.close()
        except (sqlite3.Error, OSError) as exc:
            self._disk_failed(exc)

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, isolation_level=None, timeout=10)
        # a rollback journal, synchronous: a process killed inside a transaction leaves the one
        # before it (the next open rolls the journal back), and nothing stays open between two
        conn.execute("PRAGMA journal_mode=DELETE")
        conn.execute("PRAGMA synchronous=FULL")
        return conn

    @staticmethod
    def _create(conn: sqlite3.Connection) -> None:
        cols = ", ".join(f"{k} {t}" for k, t in COLUMNS.items())
        indexes = " ".join(f"CREATE INDEX recordings_{c} ON recordings ({c}, id);" for c in set(SORTS.values()) - {"id"})
        conn.executescript(f"""
            BEGIN;
            DROP TABLE IF EXISTS recordings;
            DROP TABLE IF EXISTS summaries;
            CREATE TABLE recordings ({cols});
            CREATE TABLE summaries (id TEXT PRIMARY KEY, row TEXT NOT NULL);
            {indexes}
            PRAGMA user_version = {SCHEMA_VERSION};
            COMMIT;""")

    def close(self) -> None:
        """Write what is pending to the file, then close."""
        with self._lock:
            self._closing = True
            self._wake.notify()
        self._writer.join(timeout=30)
        with self._lock:
            self._mem.close()

    # --- writing -----------------------------------------------------------
    def _write(self, work: Callable[[sqlite3.Connection], None]) -> None:
        """``work`` in one transaction in memory now, and in the file by the
        index's writer thread: a slow disk (an fsync behind other writes)
        never holds up a request or the end of a run.  A process killed
        before the file has it loses nothing: the next start finds the file
        row's signature stale and reads the recording again."""
        with self._lock:
            _transaction(self._mem, work)
            self._facets = None
            self._pending.append(work)
            self._wake.notify()

    def _persist(self) -> None:
        """The writer thread: every pending change in one transaction of the file."""
        while True:
            with self._lock:
                while not self._pending and not self._closing:
                    self._wake.wait()
                works, self._pending = self._pending, []
                if not works and self._closing:
                    return
            try:
                disk = self._connect()
                try:
                    _transaction(disk, lambda c: [w(c) for w in works])
                finally:
                    disk.close()
            except (sqlite3.Error, OSError) as exc:
                self._disk_failed(exc)
                continue
            if self._disk_failing:
                log.warning("recordings index %s is written again", self.path)
                self._disk_failing = None

    def _disk_failed(self, exc: Exception) -> None:
        if not self._disk_failing:
            log.warning("recordings index %s cannot be written (%s): the list goes on from memory; the next "
                        "start reconciles the file with the recordings", self.path, exc)
        self._disk_failing = str(exc)

    def put(self, rows: Iterable[dict]) -> None:
        """Insert or replace rows (``columns_of``), all in one transaction."""
        rows = list(rows)
        if not rows:
            return
        names = list(COLUMNS)
        sql = f"INSERT OR REPLACE INTO recordings ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})"
        values = [[r[n] for n in names] for r in rows]
        summaries = [(r["id"], r["row"]) for r in rows]

        def work(c):
            c.executemany(sql, values)
            c.executemany("INSERT OR REPLACE INTO summaries (id, row) VALUES (?, ?)", summaries)
        self._write(work)

    def remove(self, ids: Iterable[str]) -> None:
        ids = [(i,) for i in ids]
        if ids:
            self._write(lambda c: (c.executemany("DELETE FROM recordings WHERE id = ?", ids),
                                   c.executemany("DELETE FROM summaries WHERE id = ?", ids)))

    def set_notes(self, rec_id: str, notes: str | None, notes_sig: str) -> None:
        self._write(lambda c: c.execute("UPDATE recordings SET notes = ?, notes_sig = ? WHERE id = ?",
                                        (notes, notes_sig, rec_id)))

    # --- reading -----------------------------------------------------------
    def _read(self, sql: str, args=()) -> list[tuple]:
        with self._lock:
            return self._mem.execute(sql, args).fetchall()

    def signatures(self) -> dict[str, tuple[str, str, str]]:
        """id -> (file signature, notes signature, state) of every row."""
        return {r[0]: (r[1], r[2], r[3]) for r in self._read("SELECT id, sig, notes_sig, state FROM recordings")}

    def count(self) -> int:
        return self._read("SELECT COUNT(*) FROM recordings")[0][0]

    def total_bytes(self) -> int:
        return self._read("SELECT COALESCE(SUM(size_bytes), 0) FROM recordings")[0][0]

    def ages(self) -> list[tuple[str, int, int]]:
        """(id, start_ns, size_bytes) of every row."""
        return self._read("SELECT id, start_ns, COALESCE(size_bytes, 0) FROM recordings")

    def page(self, query: Query) -> tuple[list[dict], int, str | None]:
        """(rows, total matching, next cursor or None) of ``query``.  Each row
        is the listed summary with ``notes`` and the private ``_sig`` and
        ``_notes_sig`` its caller checks against the files."""
        descending = query.sort.startswith("-")
        name = query.sort.lstrip("-")
        column = SORTS.get(name)
        if column is None:
            raise IndexQueryError("sort", query.sort, f"sort={query.sort!r} is not a sort: allowed "
                                  f"{', '.join(SORTS)}, each with a leading - for descending (default -start)")
        where, args = self._where(query)
        total = self._read(f"SELECT COUNT(*) FROM recordings {where}", args)[0][0]
        # keyset paging on (missing?, value, id): a row added or removed between two pages neither
        # repeats nor hides another.  Rows with the value come first, in order, then those without
        # (by id), each part one scan of the (column, id) index.
        order = " DESC" if descending else ""
        cmp = "<" if descending else ">"
        missing, value, last_id = 0, None, None
        if query.cursor:
            missing, value, last_id = self._decode_cursor(query.cursor, query.sort)
        found: list[tuple] = []
        want = query.limit + 1
        and_ = " AND " if where else "WHERE "
        if not missing:
            sql = (f"SELECT id, notes, sig, notes_sig, 0, {column}, id FROM recordings {where}{and_}"
                   f"{column} IS NOT NULL" + (f" AND ({column}, id) {cmp} (?, ?)" if last_id is not None else "")
                   + f" ORDER BY {column}{order}, id{order} LIMIT ?")
            found = self._read(sql, [*args, *([value, last_id] if last_id is not None else []), want])
            last_id = None
        if len(found) < want:
            sql = (f"SELECT id, notes, sig, notes_sig, 1, NULL, id FROM recordings {where}{and_}{column} IS NULL"
                   + (f" AND id {cmp} ?" if last_id is not None else "") + f" ORDER BY id{order} LIMIT ?")
            found += self._read(sql, [*args, *([last_id] if last_id is not None else []), want - len(found)])
        more = len(found) > query.limit
        found = found[:query.limit]
        ids = [r[0] for r in found]
        summaries = dict(self._read(f"SELECT id, row FROM summaries WHERE id IN ({', '.join('?' * len(ids))})",
                                    ids)) if ids else {}
        rows = []
        for rec_id, notes, sig, notes_sig, *_ in found:
            out = json.loads(summaries[rec_id])
            out.update(notes=notes, _sig=sig, _notes_sig=notes_sig)
            rows.append(out)
        cursor = self._encode_cursor(query.sort, list(found[-1][4:])) if more else None
        return rows, total, cursor

    def facets(self) -> dict[str, list[str]]:
        """The values each filter can take, over every row (read again after a change)."""
        facets = self._facets
        if facets is None:
            facets = self._facets = {name: [r[0] for r in self._read(
                f"SELECT DISTINCT {name} FROM recordings WHERE {name} IS NOT NULL ORDER BY {name}")]
                for name in FACETS}
        return facets

    @staticmethod
    def _where(query: Query) -> tuple[str, list]:
        parts, args = [], []
        for name in FILTERS:
            value = getattr(query, name)
            if value:
                parts.append(f"{name} = ?")
                args.append(value)
        if query.since_ns is not None:
            parts.append("start_ns >= ?")
            args.append(query.since_ns)
        if query.until_ns is not None:
            parts.append("start_ns < ?")
            args.append(query.until_ns)
        if query.q:
            like = "%" + query.q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            parts.append("(id LIKE ? ESCAPE '\\' OR notes LIKE ? ESCAPE '\\' OR preset LIKE ? ESCAPE '\\')")
            args += [like, like, like]
        return ("WHERE " + " AND ".join(parts)) if parts else "", args

    @staticmethod
    def _encode_cursor(sort: str, last: list) -> str:
        return base64.urlsafe_b64encode(json.dumps([sort, *last]).encode()).decode().rstrip("=")

    @staticmethod
    def _decode_cursor(cursor: str, sort: str) -> list:
        try:
            got = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
            if not (isinstance(got, list) and len(got) == 4 and got[1] in (0, 1) and isinstance(got[3], str)
                    and (got[2] is None or isinstance(got[2], (int, float, str))) and not isinstance(got[2], bool)):
                raise ValueError
        except ValueError:
            raise IndexQueryError("cursor", cursor[:80], "cursor is not one this server gave: pass the "
                                  "next_cursor of the previous page unchanged, or none for the first page") from None
        if got[0] != sort:
            raise IndexQueryError("cursor", cursor[:80], f"the cursor belongs to sort={got[0]!r}, not "
                                  f"sort={sort!r}: keep the sort and filters of the first page while paging")
        return got[1:]
