"""Writing a run's MCAP file at the loop's full rate (``RecordingWriter``).

Why the writer is hand-made: the stock ``mcap.writer.Writer`` costs 5-9 us
per message and a step publishes up to four messages.  Every per-step
message is protobuf with ``double`` fields only, written in full, so it has
a fixed byte layout (``layout.StepLayout``); a block of steps is written into
a reused byte buffer through strided numpy views (a few assignments per
channel, whatever the block length), compressed with zstd in a streaming
frame and indexed with numpy (``bench/bench_recording.py`` measures both
writers).

A chunk reaches the file whole or not at all: it is built in memory and
written with ``pwrite`` at the end of the last whole record, and a failed
write (a full disk) is cut off again, so the file always ends at a record
boundary and ``load`` / ``recover`` read every chunk written before.
"""
from __future__ import annotations

import errno
import math
import os
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import zstandard

from engine import __version__
from engine.telemetry import COL, N_FIELDS, N_FIELDS_WIDE

from .layout import (
    EVENTS_ID, MAGIC, OP_CHUNK, OP_CHUNK_INDEX, OP_DATA_END, OP_FOOTER, OP_HEADER, OP_MESSAGE, OP_MESSAGE_INDEX,
    OP_METADATA, OP_METADATA_INDEX, OP_SCHEMA, OP_CHANNEL, OP_STATISTICS, OP_SUMMARY_OFFSET, STATES, ZSTD_LEVEL,
    StepLayout, channel_records, dumps, iso, pack_string, pack_string_map, pack_u16_u64_map, record,
    run_metadata, schema_records, step_channels,
)


# Room kept on the disk, beside the summary, for what ``close`` writes after
# the last chunk: the end record with its metrics (a maRTHS run's ~3 kB),
# DataEnd, SummaryOffsets, Statistics and the footer.
END_ROOM = 16 << 10


def _free_bytes(fd: int) -> int | None:
    """Bytes this process may still write on the file's disk (root may use
    the blocks kept for it); None where the filesystem does not say (no
    statvfs, or no blocks at all, as some FUSE filesystems report)."""
    try:
        st = os.fstatvfs(fd)
    except OSError:
        return None
    if st.f_blocks == 0:
        return None
    return (st.f_bfree if os.geteuid() == 0 else st.f_bavail) * st.f_frsize


class RecordingWriteError(OSError):
    """Writing the recording failed: a full disk, a lost mount, any OSError
    of the operating system.

    ``errno`` is the cause's (``errno.ENOSPC`` for a full disk), ``cause``
    the OSError itself, ``path`` the file and ``steps_on_disk`` how many
    steps the file keeps: every chunk written before the error, which
    ``load`` and ``recover`` read.  Raised once by the call that met the
    error, and again by every later ``write_block``, ``write_event``,
    ``flush`` or ``tick``; ``close`` after it never raises.
    """

    def __init__(self, path, cause: OSError, steps_on_disk: int, message: str):
        super().__init__(cause.errno, message)
        self.path, self.cause, self.steps_on_disk, self.message = Path(path), cause, steps_on_disk, message

    def __str__(self) -> str:
        return self.message

    def __reduce__(self):
        # picklable with its own arguments (OSError's reduce gives errno, strerror)
        return (type(self), (self.path, self.cause, self.steps_on_disk, self.message))


class RecordingWriter:
    """Writes one run as an MCAP file, at the loop's full rate.

    Parameters
    ----------
    path : str or Path
        The file to create; an existing file is never overwritten.
    run_id : str
        The run's identifier.
    config : dict
        The full run configuration (stored as JSON in the "run" metadata).
    info : dict
        Descriptions that go with the run: ``preset``, ``version``, ``rig``,
        ``excitation`` and anything else (stored as JSON).  ``version``
        defaults to the engine's version.
    substructure : bool
        The run has a numerical substructure: record ``/eadc/substructure``.
    timing : bool
        The run is realtime or networked: record ``/eadc/timing``.
    start_ns : int, optional
        Wall clock at the run's start, ns since the Unix epoch (default: now).
        A row's log_time is ``start_ns + round(t * 1e9)``.
    chunk_seconds : float
        Close the chunk being filled once it is this old (wall time, s): a
        killed process loses at most about this much.
    compensator : bool
        The compensator identifies coefficients on line (ATS): record
        ``/eadc/compensator`` (a0, a1, a2).
    opensees : bool
        An OpenSees model drives the run: record ``/eadc/opensees``
        (target, analysis_step, analysis_t).
    chunk_bytes : int
        Close the chunk being filled once it holds this many uncompressed bytes.

    Raises
    ------
    FileExistsError
        ``path`` exists.
    RecordingWriteError
        The file could not be created or its header written (it is removed
        again).

    Notes
    -----
    Header, schemas, channels and the "run" metadata are on disk when the
    constructor returns.  Use from one thread at a time (calls are also
    serialised by a lock, so ``flush`` may come from a timer thread).  As a
    context manager, an escaping exception closes the file with state
    ``"failed"``; a normal exit without ``close`` closes it as ``"completed"``.

    Any OSError while writing (a full disk) is raised as one
    ``RecordingWriteError`` by the method that met it; the file then ends
    after the last chunk written whole, the writer takes no more steps, and
    ``close`` finishes the file if the disk lets it (the end record carries
    ``write_error``) or leaves it cut, without raising.
    """

    def __init__(self, path, *, run_id: str, config: dict, info: dict, substructure: bool,
                 timing: bool, start_ns: int | None = None, chunk_seconds: float = 1.0,
                 chunk_bytes: int = 4 << 20, compensator: bool = False, opensees: bool = False,
                 actuators: int = 1):
        self.path = Path(path)
        self.run_id = run_id
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.chunk_seconds = float(chunk_seconds)
        self.chunk_bytes = int(chunk_bytes)
        self.n_steps = 0             # steps taken by write_block
        self.n_events = 0            # events taken by write_event
        self.steps_on_disk = 0       # of those, the ones in chunks written whole
        self.events_on_disk = 0
        self.closed = False
        self.error: RecordingWriteError | None = None   # the first write error, if any
        self._layout = StepLayout(step_channels(substructure, timing, compensator=compensator, opensees=opensees,
                                                actuators=actuators))
        self._width = N_FIELDS if actuators == 1 else N_FIELDS_WIDE   # the rows write_block takes
        self._lock = threading.RLock()
        self._cctx = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._chunk: _OpenChunk | None = None
        self._unwritten: _OpenChunk | None = None   # a chunk a write error kept out
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._time_range: list[int] = []     # [first log_time, last log_time]
        self._data_crc = 0
        self._pos = 0                        # end of the last record written whole
        info = {"version": __version__, **info}
        self._schemas = schema_records(self._layout.channels)
        self._channels = channel_records(self._layout.channels)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        except FileExistsError:
            raise FileExistsError(f"{self.path}: a recording by that name exists already; "
                                  "refusing to overwrite it") from None
        except OSError as exc:   # no file at all: nothing kept, nothing to recover
            raise RecordingWriteError(self.path, exc, 0, f"{self.path}: cannot create the recording "
                                      f"({exc.strerror or exc}); nothing was written. Record to a folder "
                                      "that exists, is writable and has free space") from exc
        head = [MAGIC, record(OP_HEADER, pack_string("") + pack_string(f"eadc-lab {__version__}")),
                *self._schemas, *self._channels]
        head.append(self._metadata("run", run_metadata(run_id, config, info, substructure, timing, self.start_ns,
                                                            compensator, opensees, actuators),
                                   at=sum(map(len, head))))
        try:
            self._emit(head)
        except OSError as exc:   # not even the header: leave no file that says nothing
            os.close(self._fd)
            self.path.unlink(missing_ok=True)
            self.closed = True
            raise RecordingWriteError(self.path, exc, 0, f"{self.path}: cannot write the recording's header "
                                      f"({exc.strerror or exc}); the file was removed. Free space on the "
                                      "disk or record to another folder") from exc

    # -- public API
    def write_block(self, rows: np.ndarray) -> None:
        """Record ``len(rows)`` steps: a (n, N_FIELDS) float64 array in the
        column order of ``engine.telemetry.FIELDS``.

        Raises
        ------
        ValueError
            Rows of the wrong shape, or a ``t`` that is not finite.
        RecordingWriteError
            A chunk could not be written (or an earlier one could not).
        """
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self._width:
            raise ValueError(f"write_block wants rows of shape (n, {self._width}) in the order of "
                             f"engine.telemetry.WIDE_FIELDS, got shape {rows.shape}")
        if len(rows) == 0:
            return
        t = rows[:, COL["t"]]
        if not np.isfinite(t).all():
            raise ValueError("write_block: column t holds NaN or inf; every step needs its time")
        log_time = self.start_ns + np.rint(t * 1e9).astype(np.int64)
        if log_time.min() < 0:
            raise ValueError("write_block: t lies before the Unix epoch (start_ns + t < 0)")
        with self._lock:
            self._check_writable()
            S = self._layout.size
            done = 0
            while done < len(rows):
                chunk = self._open_chunk()
                room = (self.chunk_bytes - chunk.size) // S
                if room < 1 and chunk.size:
                    self._close_chunk()      # full: no room for another step
                    continue
                part = slice(done, min(len(rows), done + max(1, room)))
                self._add_steps(chunk, rows[part], log_time[part])
                done = part.stop
                if chunk.size + S > self.chunk_bytes:
                    self._close_chunk()
            self._close_chunk_if_old()

    def write_event(self, t: float, kind: str, message: str, values: dict | None = None,
                    severity: str | None = None) -> None:
        """Record an event on ``/eadc/events`` at run time ``t`` (s), with its
        ``severity`` (info, warning, alarm; ``engine.events``) where given.

        Raises
        ------
        RecordingWriteError
            As ``write_block``.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"write_event: t must be a finite time in s, got {t}")
        event = {"t": t, "kind": str(kind), "message": str(message), "values": values or {}}
        if severity is not None:
            event["severity"] = str(severity)
        data = dumps(event).encode()
        log_time = self.start_ns + round(t * 1e9)
        if log_time < 0:
            raise ValueError("write_event: t lies before the Unix epoch (start_ns + t < 0)")
        with self._lock:
            self._check_writable()
            chunk = self._open_chunk()
            rec = record(OP_MESSAGE, struct.pack("<HIQQ", EVENTS_ID, self.n_events & 0xFFFFFFFF,
                                                 log_time, log_time) + data)
            chunk.events.append((log_time, chunk.size))
            chunk.add(rec, log_time, log_time)
            self.n_events += 1
            if chunk.size >= self.chunk_bytes:
                self._close_chunk()
            self._close_chunk_if_old()

    def flush(self) -> None:
        """Write the chunk being filled to the file (the OS holds it from
        then on: a killed process does not lose it).

        Raises
        ------
        RecordingWriteError
            As ``write_block``.
        """
        with self._lock:
            if not self.closed:
                self._check_writable()
                self._close_chunk()

    def tick(self) -> None:
        """Write the chunk being filled if it is older than ``chunk_seconds``:
        the owner calls this when nothing new arrives, so that a stalled run
        still has its last second on disk.

        Raises
        ------
        RecordingWriteError
            As ``write_block``.
        """
        with self._lock:
            if not self.closed:
                self._check_writable()
                self._close_chunk_if_old()

    def close(self, state: str, reason: str | None = None, metrics: dict | None = None, *,
              recovered_note: str | None = None) -> None:
        """Finish the file: last chunk, "run_end" metadata, summary, footer,
        fsync.  ``state`` is one of ``STATES``; ``recovered_note`` (for
        ``recover``) says what a rewritten file was recovered from.  A second
        call does nothing.

        After a write error this never raises: it writes what the disk
        takes (the chunk the error kept out, the end record with
        ``write_error``, the summary) and otherwise leaves the file cut after
        its last whole chunk, which ``load`` and ``recover`` read.

        Raises
        ------
        RecordingWriteError
            Only if this is the first write error (the file is then left
            cut after its last whole chunk).
        """
        if state not in STATES:
            raise ValueError(f"close: state must be one of {', '.join(STATES)}, got {state!r}")
        with self._lock:
            if self.closed:
                return
            self.closed = True
            earlier = self.error
            try:
                if earlier is None:
                    self._close_chunk()
                elif self._unwritten is not None:
                    self._retry_unwritten()
                end = {"state": state, "reason": "" if reason is None else str(reason),
                       "metrics": dumps(metrics or {}), "n_steps": str(self.steps_on_disk),
                       "n_events": str(self.events_on_disk)}
                end_ns = time.time_ns()
                end |= {"end_time": iso(end_ns), "end_ns": str(end_ns)}
                if recovered_note is not None:
                    end["recovered_note"] = recovered_note
                if earlier is not None:
                    end["write_error"] = earlier.message
                run_end = self._metadata("run_end", end, self._pos)
                data_end = record(OP_DATA_END, struct.pack("<I", zlib.crc32(run_end, self._data_crc)))
                start = self._pos + len(run_end) + len(data_end)
                self._emit([run_end, data_end, self._summary(start)])
                os.fsync(self._fd)
            except OSError as exc:
                if earlier is None:
                    raise self._failed(exc, "finishing the recording") from exc
            finally:
                os.close(self._fd)

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None:
            self.close("failed", str(exc) or exc_type.__name__)
        else:
            self.close("completed")
        return False

    # -- file output
    def _emit(self, parts: list[bytes]) -> None:
        """Write ``parts`` one after the other at the end of the last whole
        record; on an error, cut the file back there (never a part-written
        record) and raise."""
        at = self._pos
        try:
            for part in parts:
                view = memoryview(part)
                done = 0
                while done < len(view):
                    done += os.pwrite(self._fd, view[done:], at + done)
                at += done
        except OSError:
            try:
                os.ftruncate(self._fd, self._pos)
            except OSError:
                pass  # the part-written tail stays; the reader stops at it as at any cut
            raise
        for part in parts:
            self._data_crc = zlib.crc32(part, self._data_crc)
        self._pos = at

    def _metadata(self, name: str, meta: dict[str, str], at: int) -> bytes:
        """A Metadata record to be written at offset ``at``, and its index."""
        rec = record(OP_METADATA, pack_string(name) + pack_string_map(meta))
        self._metadata_indexes.append(record(OP_METADATA_INDEX, struct.pack("<QQ", at, len(rec)) + pack_string(name)))
        return rec

    def _write_error(self, exc: OSError, doing: str) -> RecordingWriteError:
        what = (f"the file keeps the {self.steps_on_disk} steps and {self.events_on_disk} events written "
                f"before (eadc recover {self.path} finishes it if the run cannot)")
        return RecordingWriteError(self.path, exc, self.steps_on_disk,
                                   f"{self.path}: {doing} failed ({exc.strerror or exc}); {what}; free "
                                   "space on the disk or record to another folder")

    def _failed(self, exc: OSError, doing: str) -> RecordingWriteError:
        self.error = self._write_error(exc, doing)
        return self.error

    def _check_writable(self) -> None:
        if self.closed:
            raise RuntimeError(f"{self.path}: the recording is closed")
        if self.error is not None:
            raise RecordingWriteError(self.path, self.error.cause, self.steps_on_disk,
                                      f"the recording takes no more steps after a write error: {self.error}")

    # -- chunks
    def _open_chunk(self) -> "_OpenChunk":
        if self._chunk is None:
            self._chunk = _OpenChunk(self._cctx.compressobj())
        return self._chunk

    def _add_steps(self, chunk: "_OpenChunk", rows: np.ndarray, log_time: np.ndarray) -> None:
        data = self._layout.encode(rows, self.n_steps, log_time)
        chunk.steps.append((chunk.size, log_time.astype("<u8")))
        chunk.add(data, int(log_time.min()), int(log_time.max()))
        chunk.n_steps += len(rows)
        self.n_steps += len(rows)

    def _close_chunk_if_old(self) -> None:
        c = self._chunk
        if c is not None and time.monotonic() - c.opened >= self.chunk_seconds:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Compress the chunk being filled and write its Chunk record and
        MessageIndex records, all at once."""
        c, self._chunk = self._chunk, None
        if c is None or c.size == 0:
            return
        exc = self._write_chunk(c)
        if exc is not None:
            self._unwritten = c   # close tries it once more
            raise self._failed(exc, f"writing a chunk of {c.n_steps} steps") from exc

    def _retry_unwritten(self) -> None:
        """After a write error (close): the chunk it kept out, if the disk
        takes it now."""
        c, self._unwritten = self._unwritten, None
        self._write_chunk(c)

    def _write_chunk(self, c: "_OpenChunk") -> OSError | None:
        """Write ``c``'s records where the file now ends and count it as on
        disk; the OSError where the disk refused them (nothing counted).

        A chunk that would leave the disk too little room for the file's
        end (``_end_room``) is refused as a full disk before it is written:
        so when the disk fills up, ``close`` can still write the end record
        and summary, and every stock reader opens the file (one that ends
        without its footer only reads record by record)."""
        parts = self._chunk_records(c, self._pos)
        need = sum(map(len, parts)) + self._end_room()
        free = _free_bytes(self._fd)
        if free is not None and free < need:
            return OSError(errno.ENOSPC, f"No space left on device ({free} bytes free; the next chunk and "
                                         f"the file's end need {need})")
        try:
            self._emit(parts)
        except OSError as exc:
            return exc
        self._commit(c)
        return None

    def _chunk_records(self, c: "_OpenChunk", chunk_start: int) -> list[bytes]:
        """The Chunk record of ``c`` and its MessageIndex records, to be
        written at ``chunk_start``; leaves the ChunkIndex in ``c.index``."""
        compressed = c.compressed()
        clen = sum(map(len, compressed))
        head = struct.pack("<QQQI", c.t_min, c.t_max, c.size, c.crc) + pack_string("zstd") + struct.pack("<Q", clen)
        parts = [struct.pack("<BQ", OP_CHUNK, len(head) + clen) + head, *compressed]
        chunk_len = len(parts[0]) + clen
        # MessageIndex: (log_time, offset in the uncompressed records) per message.
        index_offsets: dict[int, int] = {}
        pos = index_start = chunk_start + chunk_len
        S = self._layout.size
        if c.steps:
            n = c.n_steps
            times = np.concatenate([ts for _, ts in c.steps])
            base = np.concatenate([p + S * np.arange(len(ts), dtype="<u8") for p, ts in c.steps])
            for ch, o in zip(self._layout.channels, self._layout.offsets):
                entries = np.empty((n, 2), "<u8")
                entries[:, 0] = times
                entries[:, 1] = base + o
                index_offsets[ch.id] = pos
                parts.append(record(OP_MESSAGE_INDEX, struct.pack("<HI", ch.id, 16 * n) + entries.tobytes()))
                pos += len(parts[-1])
        if c.events:
            index_offsets[EVENTS_ID] = pos
            body = b"".join(struct.pack("<QQ", ts, off) for ts, off in c.events)
            parts.append(record(OP_MESSAGE_INDEX, struct.pack("<HI", EVENTS_ID, len(body)) + body))
            pos += len(parts[-1])
        c.index = record(OP_CHUNK_INDEX, struct.pack("<QQQQ", c.t_min, c.t_max, chunk_start, chunk_len)
                         + pack_u16_u64_map(index_offsets) + struct.pack("<Q", pos - index_start)
                         + pack_string("zstd") + struct.pack("<QQ", clen, c.size))
        return parts

    def _commit(self, c: "_OpenChunk") -> None:
        """What the summary says about a chunk, once it is on disk."""
        self._chunk_indexes.append(c.index)
        self.steps_on_disk += c.n_steps
        self.events_on_disk += len(c.events)
        if self._time_range:
            self._time_range = [min(self._time_range[0], c.t_min), max(self._time_range[1], c.t_max)]
        else:
            self._time_range = [c.t_min, c.t_max]

    # -- end of file
    def _end_room(self) -> int:
        """Bytes ``close`` writes after the last chunk, at most: the summary
        as it stands and ``END_ROOM`` for the end record (its metrics) and
        the rest."""
        return END_ROOM + sum(len(r) for group in (self._schemas, self._channels, self._chunk_indexes,
                                                   self._metadata_indexes) for r in group)

    def _summary(self, summary_start: int) -> bytes:
        """Summary section, SummaryOffsets and Footer, to be written at
        ``summary_start``."""
        first, last = self._time_range or [0, 0]
        # every step publishes one message on each channel
        counts = {ch.id: self.steps_on_disk for ch in self._layout.channels} | {EVENTS_ID: self.events_on_disk}
        statistics = record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", sum(counts.values()), len(self._schemas), len(self._channels), 0,
            len(self._metadata_indexes), len(self._chunk_indexes), first, last)
            + pack_u16_u64_map(counts))
        groups = [(OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                  (OP_STATISTICS, [statistics]), (OP_CHUNK_INDEX, self._chunk_indexes),
                  (OP_METADATA_INDEX, self._metadata_indexes)]
        out, pos, offsets = [], summary_start, []
        for opcode, records in groups:
            if not records:
                continue
            start = pos
            out.extend(records)
            pos += sum(map(len, records))
            offsets.append(record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, start, pos - start)))
        summary_offset_start = pos
        out.extend(offsets)
        footer = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        body = b"".join(out) + footer
        return body + struct.pack("<I", zlib.crc32(body)) + MAGIC


class _OpenChunk:
    """The chunk being filled: a streaming zstd frame plus what its
    MessageIndex records and Chunk header need."""

    def __init__(self, zobj):
        self.zobj = zobj
        self.parts: list[bytes] = []
        self.size = 0                   # uncompressed bytes so far
        self.crc = 0                    # of the uncompressed bytes
        self.t_min = 2**64 - 1
        self.t_max = 0
        self.n_steps = 0
        self.steps: list[tuple[int, np.ndarray]] = []   # (offset, log_times) per block
        self.events: list[tuple[int, int]] = []         # (log_time, offset)
        self.opened = time.monotonic()
        self.index: bytes = b""         # its ChunkIndex record, once built
        self._compressed: list[bytes] | None = None

    def add(self, data, t_min: int, t_max: int) -> None:
        out = self.zobj.compress(data)
        if out:
            self.parts.append(out)
        self.crc = zlib.crc32(data, self.crc)
        self.size += len(data)
        self.t_min = min(self.t_min, t_min)
        self.t_max = max(self.t_max, t_max)

    def compressed(self) -> list[bytes]:
        """The whole zstd frame (ended once; a retry gets the same bytes)."""
        if self._compressed is None:
            self._compressed = [*self.parts, self.zobj.flush()]
        return self._compressed
