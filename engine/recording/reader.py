"""Reading a run's MCAP file: every step and event (``load``), or what a
recordings list shows without decoding the steps (``summary``).

A complete file is read through its summary section; a cut one (a killed
process, a full disk) record by record up to its last whole chunk, with a
``RecordingWarning``.  Reading mirrors the writer: the message data of a
whole chunk is viewed as a strided float64 array, never decoded message by
message.
"""
from __future__ import annotations

import json
import os
import struct
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import zstandard

from .layout import (
    EVENTS_ID, FOOTER_LEN, FORMAT_VERSION, MAGIC, MESSAGE_HEAD, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_MESSAGE,
    OP_MESSAGE_INDEX, OP_METADATA, OP_METADATA_INDEX, OP_STATISTICS, READABLE_VERSIONS, SIGNALS, Cursor,
    RecordingError, RecordingWarning, Short, StepLayout, parse_metadata, step_channels,
)

@dataclass
class Recording:
    """A run read back from its MCAP file.

    ``signals`` maps field names of ``engine.telemetry.FIELDS`` to float64
    arrays of length ``n_steps`` (of every m-th step, from ``load_every``;
    empty where ``load`` handed the steps to a callback); fields of channels the run did not record
    (substructure, timing) are absent.  ``state`` is the one the writer
    closed with, or ``"incomplete"`` for a cut file.  ``complete`` says the
    file has its end record, summary and footer.  ``recovered_note`` says how
    a cut file was read or recovered (None for an intact run).
    ``write_error`` says why the writer stopped writing steps early (a full
    disk: the file holds the steps before it), None if it did not.
    ``format_version`` is the layout's (``layout.READABLE_VERSIONS``).
    """
    path: Path
    run_id: str
    info: dict
    config: dict
    signals: dict[str, np.ndarray]
    events: list[dict]
    state: str
    reason: str | None
    metrics: dict
    n_steps: int
    complete: bool
    recovered_note: str | None
    start_ns: int = 0
    substructure: bool = False
    timing: bool = False
    compensator: bool = False
    write_error: str | None = None
    format_version: int = FORMAT_VERSION


class _Scan:
    """Walks the top-level records of a file: reads the contents asked for,
    seeks past the others, and stops at the first record the file does not
    hold whole (a cut file) or at the Footer."""

    def __init__(self, f, path: Path):
        self.f, self.path = f, path
        self.size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if not head:
                raise RecordingError(f"{path}: not an MCAP file (the file is empty)")
            if len(head) < len(MAGIC) and MAGIC.startswith(head):
                raise RecordingError(f"{path}: truncated header: the file ends after "
                                     f"{len(head)} bytes, inside the MCAP magic")
            raise RecordingError(f"{path}: not an MCAP file (it does not start with the "
                                 "MCAP magic bytes)")
        self.pos = len(MAGIC)
        self.cut_at: int | None = None      # where the readable records end, if cut
        self.cut_why = ""

    def records(self, want) -> Iterator[tuple[int, int, int, bytes | None]]:
        """(offset, opcode, length, content or None) per record; ``want(opcode)``
        says whether to read the content."""
        while True:
            head = self.f.read(9)
            if len(head) < 9:
                self._cut("the file ends inside a record header" if head
                          else "the file ends between two records")
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode == 0:
                self._cut("the bytes there are not an MCAP record (opcode 0)")
                return
            if self.pos + 9 + length > self.size:
                self._cut(f"the record there (opcode 0x{opcode:02x}) ends beyond the end "
                          "of the file")
                return
            content = None
            if want(opcode):
                content = self.f.read(length)
            else:
                self.f.seek(length, os.SEEK_CUR)
            offset, self.pos = self.pos, self.pos + 9 + length
            yield offset, opcode, length, content
            if opcode == OP_FOOTER:
                return

    def _cut(self, why: str) -> None:
        self.cut_at, self.cut_why = self.pos, why


def _has_footer(f, size: int) -> tuple[int, int] | None:
    """(summary_start, summary_offset_start) if the file ends with a Footer
    and the magic, else None."""
    if size < 2 * len(MAGIC) + FOOTER_LEN:
        return None
    f.seek(size - len(MAGIC) - FOOTER_LEN)
    tail = f.read(FOOTER_LEN + len(MAGIC))
    if tail[-len(MAGIC):] != MAGIC:
        return None
    opcode, length, s_start, so_start, _crc = struct.unpack("<BQQQI", tail[:FOOTER_LEN])
    if opcode != OP_FOOTER or length != 20 or s_start > size or so_start > size:
        return None
    return s_start, so_start


class _RunMeta:
    """The "run" metadata of a file, decoded."""

    def __init__(self, meta: dict[str, str], path: Path):
        if meta.get("format") != "eadc-lab" or "run_id" not in meta:
            raise RecordingError(f"{path}: no eadc run metadata (the \"run\" record is not "
                                 "one written by eadc-lab)")
        version = meta.get("format_version", "")
        if version not in {str(v) for v in READABLE_VERSIONS}:
            raise RecordingError(f"{path}: recording layout version {version!r} is not one this "
                                 f"eadc-lab reads ({', '.join(map(str, READABLE_VERSIONS))}); use a "
                                 "matching eadc-lab version")
        self.version = int(version)
        try:
            self.run_id = meta["run_id"]
            self.start_ns = int(meta["start_ns"])
            self.substructure = meta["substructure"] == "true"
            self.timing = meta["timing"] == "true"
            self.compensator = meta.get("compensator") == "true"   # written since the ATS compensator
            self.config = json.loads(meta["config"])
            self.info = json.loads(meta["info"])
        except (KeyError, ValueError) as exc:
            raise RecordingError(f"{path}: the \"run\" metadata is damaged ({exc})") from None
        self.start_time = meta.get("start_time", "")
        self.layout = StepLayout(step_channels(self.substructure, self.timing, self.version, self.compensator))


class _ChunkError(Exception):
    """A Chunk record whose contents cannot be decoded."""


def _decompress(content: bytes) -> bytes:
    c = Cursor(content)
    _t0, _t1, usize, ucrc = c.unpack("<QQQI")
    compression = c.string()
    (clen,) = c.unpack("<Q")
    data = c.take(clen)
    try:
        if compression == "zstd":
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif compression == "":
            out = data
        elif compression == "lz4":
            import lz4.frame
            out = lz4.frame.decompress(data)
        else:
            raise _ChunkError(f"unknown compression {compression!r}")
    except zstandard.ZstdError as exc:
        raise _ChunkError(f"zstd: {exc}") from None
    if len(out) != usize:
        raise _ChunkError(f"{len(out)} bytes after decompression, the header says {usize}")
    if ucrc and zlib.crc32(out) != ucrc:
        raise _ChunkError("CRC mismatch: the chunk is damaged")
    return out


class _Decoded:
    """What the chunks of a file held, collected in file order."""

    def __init__(self, layout: StepLayout, first_step: int = 0, steps=None):
        self.layout = layout
        self.values: list[list[np.ndarray]] = []     # per segment, one (m, nf) per channel
        self.steps = steps                           # given: segments go to it, none is kept
        self.events: list[dict] = []
        self.first_step = first_step
        self.n_steps = first_step                    # the next step's index
        self.chunks = 0

    def add_chunk(self, content: bytes) -> None:
        """Decode one Chunk record; on error nothing of it is kept."""
        data = _decompress(content)
        raw = np.frombuffer(data, np.uint8)
        layout = self.layout
        first_id = layout.channels[0].id
        pos, n = 0, self.n_steps
        values, events, firsts = [], [], []
        while pos < len(data):
            if len(data) - pos < 9:
                raise _ChunkError(f"record at chunk offset {pos} is cut")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            end = pos + 9 + length
            if end > len(data):
                raise _ChunkError(f"record at chunk offset {pos} runs past the chunk")
            if opcode == OP_MESSAGE:
                if length < 22:
                    raise _ChunkError(f"message at chunk offset {pos} is too short")
                (channel,) = struct.unpack_from("<H", data, pos + 9)
                if channel == first_id:
                    m = layout.count_steps(raw, pos)
                    if m == 0:
                        raise _ChunkError(f"step at chunk offset {pos} does not have the "
                                          "layout of this run's channels")
                    seq, vals = layout.views(data, pos, m)
                    if not np.array_equal(seq, (np.arange(n, n + m, dtype=np.uint64)
                                                & 0xFFFFFFFF).astype(np.uint32)):
                        raise _ChunkError(f"steps at chunk offset {pos} are out of sequence "
                                          f"(a step is missing before step {n})")
                    values.append(vals)
                    firsts.append(n)
                    n += m
                    pos += m * layout.size
                    continue
                if channel == EVENTS_ID:
                    try:
                        events.append(json.loads(data[pos + MESSAGE_HEAD:end]))
                    except ValueError as exc:
                        raise _ChunkError(f"event at chunk offset {pos}: {exc}") from None
                else:
                    raise _ChunkError(f"message on unexpected channel {channel} at chunk "
                                      f"offset {pos}")
            pos = end
        if self.steps is None:
            self.values.extend(values)
        else:  # only once the whole chunk decoded: a damaged one gives nothing
            for first, vals in zip(firsts, values):
                self.steps(first, self._columns(vals))
        self.events.extend(events)
        self.n_steps = n
        self.chunks += 1

    def _columns(self, vals: list[np.ndarray]) -> dict[str, np.ndarray]:
        """One segment's steps by field name (views into the chunk's data)."""
        out = {}
        for ch, block in zip(self.layout.channels, vals):
            for j, name in enumerate(ch.fields):
                out.setdefault(name, block[:, j])
        return out

    def signals(self, path: Path) -> dict[str, np.ndarray]:
        out = {}
        for i, ch in enumerate(self.layout.channels):
            parts = [seg[i] for seg in self.values]
            block = (np.concatenate(parts) if parts
                     else np.empty((0, len(ch.fields))))
            for j, name in enumerate(ch.fields):
                if name == "t" and "t" in out:
                    if not np.array_equal(out["t"], block[:, j]):
                        raise RecordingError(f"{path}: the t of {ch.topic} differs from "
                                             "the t of /eadc/signals")
                    continue
                out[name] = np.ascontiguousarray(block[:, j])
        return out


def _open(path) -> tuple[Path, Any]:
    path = Path(path)
    try:
        return path, open(path, "rb")
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a directory, not a recording") from None


def load(path, steps=None) -> Recording:
    """Read a recording: every step and event, the run's configuration and
    its end state.

    ``steps``, if given, is called as ``steps(first_step, columns)`` for each
    run of steps as its chunk is decoded (``columns``: field name -> float64
    array, valid only during the call), and the Recording's ``signals`` are
    left empty: the memory taken is one chunk's, whatever the file's length.

    A cut file (the process was killed, no summary or footer) is read up to
    its last whole chunk, with a ``RecordingWarning`` saying how many steps
    were recovered; its state is ``"incomplete"``.

    Raises
    ------
    RecordingError
        Not an MCAP file, cut inside its header, or not an eadc-lab run.
    """
    path, f = _open(path)
    with f:
        scan = _Scan(f, path)
        run: _RunMeta | None = None
        run_end: dict[str, str] | None = None
        decoded: _Decoded | None = None
        data_end = False
        damaged = ""
        try:
            for offset, opcode, _length, content in scan.records(
                    lambda op: op in (OP_METADATA, OP_CHUNK)):
                if opcode == OP_METADATA:
                    name, meta = parse_metadata(content)
                    if name == "run" and run is None:
                        run = _RunMeta(meta, path)
                        decoded = _Decoded(run.layout, steps=steps)
                    elif name == "run_end":
                        run_end = meta
                elif opcode == OP_CHUNK:
                    if decoded is None:
                        raise RecordingError(f"{path}: no eadc run metadata before the first "
                                             "chunk")
                    try:
                        decoded.add_chunk(content)
                    except (_ChunkError, Short) as exc:
                        damaged = f"the chunk at byte {offset} is damaged ({exc})"
                        break
                elif opcode == OP_DATA_END:
                    data_end = True
                    break
        except (Short, UnicodeDecodeError) as exc:
            damaged = f"a record near byte {scan.pos} is damaged ({exc or 'too short'})"
        if run is None or decoded is None:
            raise RecordingError(f"{path}: no eadc run metadata (the file holds no \"run\" "
                                 "record; it was cut right after it was created, or it is not "
                                 "an eadc-lab recording)")
        complete = data_end and run_end is not None and _has_footer(f, scan.size) is not None \
            and not damaged
        signals = decoded.signals(path)

    state, reason, note, metrics = _end_of(run_end)
    if not complete:
        why = damaged or (f"{scan.cut_why} (byte {scan.cut_at} of {scan.size})"
                          if scan.cut_at is not None else "it has no summary or footer")
        if run_end is not None:
            note = (f"the file is cut after its end record: {why}; all {decoded.n_steps} "
                    "steps were read")
        else:
            note = (f"the file is cut: {why}; recovered {decoded.n_steps} steps and "
                    f"{len(decoded.events)} events from {decoded.chunks} complete chunks; "
                    "the run has no end record")
        warnings.warn(f"{path}: {note}. `eadc recover {path}` rewrites it as a complete file.",
                      RecordingWarning, stacklevel=2)
    return Recording(path=path, run_id=run.run_id, info=run.info, config=run.config,
                     signals=signals, events=decoded.events, state=state, reason=reason,
                     metrics=metrics, n_steps=decoded.n_steps, complete=bool(complete),
                     recovered_note=note, start_ns=run.start_ns,
                     substructure=run.substructure, timing=run.timing, compensator=run.compensator,
                     write_error=(run_end or {}).get("write_error") or None, format_version=run.version)


def load_every(path, every: int) -> Recording:
    """``load``, with only steps 0, every, 2 every, ... of the run kept in
    ``signals`` (``n_steps`` still counts them all): the memory taken is one
    chunk's and the steps kept, whatever the file's length.  A figure or a
    viewer shows no more than that anyway."""
    if every < 1:
        raise ValueError(f"load_every: every must be 1 or more, got {every}")
    kept: dict[str, list[np.ndarray]] = {}

    def keep(first: int, columns: dict) -> None:
        take = slice((-first) % every, None, every)   # wherever the chunk starts in the run
        for name, column in columns.items():
            kept.setdefault(name, []).append(np.array(column[take], dtype=float))   # columns live only now

    rec = load(path, steps=keep)
    rec.signals = {name: np.concatenate(parts) for name, parts in kept.items()}
    return rec


def summary(path) -> dict:
    """What a recordings list shows, without decoding the per-step data.

    Returns a dict with ``path``, ``run_id``, ``preset``, ``start_time``,
    ``start_ns``, ``info``, ``config``, ``substructure``, ``timing``,
    ``state``, ``reason``, ``metrics``, ``n_steps``, ``n_events``,
    ``complete``, ``size_bytes``, ``recovered_note``, ``write_error`` and
    ``signal_bytes`` (the memory :func:`load` would take for the steps).  A complete file is
    read through its summary section (a few small reads); a cut file through
    its record headers, ``state`` ``"incomplete"``.

    Raises
    ------
    RecordingError
        As :func:`load`.
    """
    path, f = _open(path)
    with f:
        scan = _Scan(f, path)
        out = _summary_indexed(f, scan, path)
        if out is None:
            f.seek(0)
            out = _summary_scanned(f, _Scan(f, path), path)
    return out


def _end_of(run_end: dict[str, str] | None) -> tuple[str, str | None, str | None, dict]:
    """The state, reason, recovered note and metrics a run_end record holds
    (None, a run without one: incomplete)."""
    if run_end is None:
        return "incomplete", None, None, {}
    try:
        metrics = json.loads(run_end.get("metrics", "{}"))
    except ValueError:
        metrics = {}
    return (run_end.get("state", "incomplete"), run_end.get("reason") or None,
            run_end.get("recovered_note") or None, metrics)


def _summary_dict(path: Path, size: int, run: _RunMeta, run_end: dict[str, str] | None,
                  n_steps: int, n_events: int, complete: bool) -> dict:
    state, reason, note, metrics = _end_of(run_end)
    if not complete and note is None:
        note = f"the file is cut; {n_steps} steps can be recovered"
    return {
        "path": str(path), "run_id": run.run_id, "preset": run.info.get("preset"),
        "start_time": run.start_time, "start_ns": run.start_ns, "info": run.info,
        "config": run.config, "substructure": run.substructure, "timing": run.timing,
        "compensator": run.compensator, "state": state, "reason": reason, "metrics": metrics, "n_steps": n_steps,
        "n_events": n_events, "complete": complete, "size_bytes": size,
        "recovered_note": note, "write_error": (run_end or {}).get("write_error") or None,
        "format_version": run.version, "fields": [f for ch in run.layout.channels for f in ch.fields
                                                  if f != "t" or ch is run.layout.channels[0]],
        # what load() would hold in memory: every field of every step as float64
        "signal_bytes": n_steps * sum(len(ch.fields) for ch in run.layout.channels) * 8,
    }


def _summary_indexed(f, scan: _Scan, path: Path) -> dict | None:
    """Summary through the footer and summary section; None if the file has
    none or it does not add up."""
    ends = _has_footer(f, scan.size)
    if ends is None or ends[0] == 0:
        return None
    s_start, so_start = ends
    s_end = so_start or scan.size - len(MAGIC) - FOOTER_LEN
    if not len(MAGIC) <= s_start <= s_end:
        return None
    f.seek(s_start)
    body = f.read(s_end - s_start)
    counts: dict[int, int] | None = None
    meta_at: dict[str, tuple[int, int]] = {}
    try:
        c = Cursor(body)
        while c.pos < len(body):
            opcode, length = c.unpack("<BQ")
            rec = Cursor(c.take(length))
            if opcode == OP_STATISTICS:
                rec.unpack("<QHIIIIQQ")
                counts = rec.u16_u64_map()
            elif opcode == OP_METADATA_INDEX:
                off, ln = rec.unpack("<QQ")
                meta_at[rec.string()] = (off, ln)
        records = {}
        for name in ("run", "run_end"):
            off, ln = meta_at[name]
            f.seek(off)
            c = Cursor(f.read(ln))
            opcode, length = c.unpack("<BQ")
            if opcode != OP_METADATA:
                return None
            got, meta = parse_metadata(c.take(length))
            if got != name:
                return None
            records[name] = meta
    except (Short, KeyError, UnicodeDecodeError):
        return None
    if counts is None:
        return None
    run = _RunMeta(records["run"], path)
    return _summary_dict(path, scan.size, run, records["run_end"], counts.get(SIGNALS.id, 0),
                         counts.get(EVENTS_ID, 0), True)


def _summary_scanned(f, scan: _Scan, path: Path) -> dict:
    """Summary of a cut file: the metadata records, and the step count from
    the MessageIndex records (a chunk without them is decoded)."""
    run = None
    run_end = None
    n_steps = n_events = 0
    pending: tuple[int, int] | None = None    # a chunk whose step index has not been seen
    unindexed: list[tuple[int, int]] = []
    data_end = False

    def want(op):
        return op in (OP_METADATA, OP_MESSAGE_INDEX)
    try:
        for offset, opcode, length, content in scan.records(want):
            if opcode == OP_CHUNK:
                if pending:
                    unindexed.append(pending)
                pending = (offset, length)
            elif opcode == OP_MESSAGE_INDEX:
                channel, nbytes = struct.unpack_from("<HI", content)
                pending = None
                if channel == SIGNALS.id:
                    n_steps += nbytes // 16
                elif channel == EVENTS_ID:
                    n_events += nbytes // 16
            elif opcode == OP_METADATA:
                name, meta = parse_metadata(content)
                if name == "run" and run is None:
                    run = _RunMeta(meta, path)
                elif name == "run_end":
                    run_end = meta
            elif opcode == OP_DATA_END:
                data_end = True
                break
    except (Short, struct.error, UnicodeDecodeError):
        pass
    if run is None:
        raise RecordingError(f"{path}: no eadc run metadata (the file holds no \"run\" record)")
    if pending:
        unindexed.append(pending)
    for offset, length in unindexed:      # at most the last one, in a file cut by a kill
        f.seek(offset + 9)
        d = _Decoded(run.layout, first_step=n_steps)
        try:
            d.add_chunk(f.read(length))
        except (_ChunkError, Short):
            break
        n_steps = d.n_steps
        n_events += len(d.events)
    complete = data_end and run_end is not None and _has_footer(f, scan.size) is not None
    return _summary_dict(path, scan.size, run, run_end, n_steps, n_events, complete)
