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
import re
import struct
import warnings
import zlib
from dataclasses import dataclass, field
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
    ``damage``: per damaged stretch of the file (a chunk failing its CRC or
    decompression, bytes that are no record), ``offset`` (byte),
    ``first_step`` (the first step it lost), ``resumed_at`` (the first step
    read after it; None: none was) and ``why``; empty for an intact file.
    ``n_steps`` counts the steps read, and the steps of ``signals`` skip the
    lost ones (their ``t`` shows where).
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
    opensees: bool = False
    actuators: int = 1
    write_error: str | None = None
    format_version: int = FORMAT_VERSION
    damage: list[dict] = field(default_factory=list)

    @property
    def first_bad_step(self) -> int | None:
        """The first step a damaged file lost (None: not damaged)."""
        return self.damage[0]["first_step"] if self.damage else None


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
        self.relengthed: set[int] = set()   # chunks read by their compressed size: their length was damaged
        self.cut_why = ""

    def records(self, want) -> Iterator[tuple[int, int | None, int, bytes | None]]:
        """(offset, opcode, length, content or None) per record; ``want(opcode)``
        says whether to read the content.  Bytes that are no record (a
        damaged stretch) come as one ``(offset, None, length, why)``, when a
        readable record follows them (``resync``); where none follows, the
        walk ends there, a cut file."""
        while True:
            head = self.f.read(9)
            if len(head) < 9:
                self._cut("the file ends inside a record header" if head
                          else "the file ends between two records")
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode == OP_CHUNK:
                inner = self._chunk_length()
                if inner is not None and inner != length:   # the length field is damaged, not the chunk
                    self.relengthed.add(self.pos)
                    length = inner
            why = None
            if opcode == 0 or opcode > OP_LAST:
                why = f"the bytes there are not an MCAP record (opcode 0x{opcode:02x})"
            elif self.pos + 9 + length > self.size:
                why = f"the record there (opcode 0x{opcode:02x}) ends beyond the end of the file"
            if why is not None:
                found = self.resync(self.pos + 1)
                if found is None:
                    self._cut(why)
                    return
                offset, self.pos = self.pos, found
                self.f.seek(found)
                yield offset, None, found - offset, why
                continue
            content = None
            if want(opcode):
                content = self.f.read(length)
            else:
                self.f.seek(length, os.SEEK_CUR)
            offset, self.pos = self.pos, self.pos + 9 + length
            yield offset, opcode, length, content
            if opcode == OP_FOOTER:
                return

    def _chunk_length(self) -> int | None:
        """The length a Chunk record has by the compressed size it holds
        (read ahead, the file left where it was); None: not readable or
        not within the file."""
        here = self.f.tell()
        try:
            c = Cursor(self.f.read(64))
            c.unpack("<QQQI")
            c.string()
            (clen,) = c.unpack("<Q")
        except (Short, UnicodeDecodeError):
            return None
        finally:
            self.f.seek(here)
        length = c.pos + clen
        return length if self.pos + 9 + length <= self.size else None

    def skip_to(self, pos: int) -> None:
        """Go on at ``pos`` (after a damaged chunk: the next record ``resync`` found)."""
        self.pos = pos
        self.f.seek(pos)

    def resync(self, start: int) -> int | None:
        """Where the next readable Chunk or "run_end" Metadata record begins
        at or after ``start``, found by the bytes that begin every one of
        them (the compression name "zstd" and the zstd frame magic, or the
        record name "run_end") and checked against its own lengths; None:
        no such record follows (the file is cut there)."""
        block = 1 << 20
        at = start
        while at < self.size:
            self.f.seek(at)
            data = self.f.read(block + _SYNC_SPAN)
            hits = [(m.start(), kind) for kind, pattern in _SYNC for m in pattern.finditer(data)]
            for hit, kind in sorted(hits):
                candidate = at + hit - _SYNC_BACK[kind]
                if candidate >= start and self._is_record(candidate, kind):
                    self.f.seek(self.pos)
                    return candidate
            if len(data) <= _SYNC_SPAN:
                break
            at += block
        self.f.seek(self.pos)
        return None

    def _is_record(self, pos: int, kind: str) -> bool:
        self.f.seek(pos)
        head = self.f.read(_SYNC_BACK[kind] + 16)
        if len(head) < _SYNC_BACK[kind] + 16:
            return False
        opcode, length = struct.unpack_from("<BQ", head)
        if pos + 9 + length > self.size:
            return False
        if kind == "chunk":   # content: 4 times + "zstd" (4 + 4) + compressed size (8) + the frame
            (clen,) = struct.unpack_from("<Q", head, _SYNC_BACK[kind] + 8)
            return opcode == OP_CHUNK and length == 44 + clen
        return opcode == OP_METADATA and length > 11

    def _cut(self, why: str) -> None:
        self.cut_at, self.cut_why = self.pos, why


# What begins every Chunk and "run_end" record of an eadc-lab file, and how
# far into the record it lies: resync finds the records after a damaged stretch.
_SYNC = (("chunk", re.compile(re.escape(b"\x04\x00\x00\x00zstd") + b".{8}" + re.escape(b"\x28\xb5\x2f\xfd"), re.S)),
         ("run_end", re.compile(re.escape(b"\x07\x00\x00\x00run_end"))))
_SYNC_BACK = {"chunk": 9 + 28, "run_end": 9}
_SYNC_SPAN = 64            # blocks overlap by this much, so no pattern is split
OP_LAST = OP_DATA_END + 1  # 0x10: MCAP's last opcode; an eadc file has no private ones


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
            self.opensees = meta.get("opensees") == "true"         # written since OpenSees' targets
            self.actuators = int(meta.get("actuators", "1"))      # written for two actuators only
            self.config = _stored_config(json.loads(meta["config"]))
            self.info = json.loads(meta["info"])
        except (KeyError, ValueError) as exc:
            raise RecordingError(f"{path}: the \"run\" metadata is damaged ({exc})") from None
        self.start_time = meta.get("start_time", "")
        self.layout = StepLayout(step_channels(self.substructure, self.timing, self.version, self.compensator,
                                                  self.opensees, self.actuators))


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
        self.n_read = 0                              # steps decoded (fewer than n_steps after damage)
        self.chunks = 0
        self.after_damage = False                    # the next chunk may start at a later step
        self.chunk_first = first_step                # first step of the last chunk decoded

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
                    if self.after_damage and not values:   # the first steps after a damaged stretch
                        gap = (int(seq[0]) - n) & 0xFFFFFFFF  # the sequence is the step index, mod 2^32
                        if gap >= 1 << 31:
                            raise _ChunkError(f"steps at chunk offset {pos} go back to an earlier step")
                        n += gap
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
        self.n_read += sum(len(v[0]) for v in values)
        self.chunk_first = firsts[0] if firsts else n
        self.n_steps = n
        self.chunks += 1
        self.after_damage = False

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
    were recovered; its state is ``"incomplete"``.  A damaged file (a chunk
    that fails its CRC or its decompression, bytes that are no record) is
    read around the damage: every chunk before and after it, with a
    ``RecordingWarning`` naming the first step lost; ``damage`` lists each
    damaged stretch.

    Raises
    ------
    RecordingError
        Not an MCAP file, cut inside its header, or not an eadc-lab run.
    """
    path, f = _open(path)
    with f:
        walked = _walk(f, path, steps)
    run, decoded, run_end, damage = walked.run, walked.decoded, walked.run_end, walked.damage
    signals = decoded.signals(path)

    state, reason, note, metrics = _end_of(run_end)
    if not walked.complete:
        if damage:
            note = damage_note(damage, decoded.n_read, len(decoded.events))
        else:
            scan = walked.scan
            why = (f"{scan.cut_why} (byte {scan.cut_at} of {scan.size})"
                   if scan.cut_at is not None else "it has no summary or footer")
            if run_end is not None:
                note = (f"the file is cut after its end record: {why}; all {decoded.n_read} "
                        "steps were read")
            else:
                note = (f"the file is cut: {why}; recovered {decoded.n_read} steps and "
                        f"{len(decoded.events)} events from {decoded.chunks} complete chunks; "
                        "the run has no end record")
        warnings.warn(f"{path}: {note}. `eadc recover {path}` rewrites it as a complete file.",
                      RecordingWarning, stacklevel=2)
    return Recording(path=path, run_id=run.run_id, info=run.info, config=run.config,
                     signals=signals, events=decoded.events, state=state, reason=reason,
                     metrics=metrics, n_steps=decoded.n_read, complete=walked.complete,
                     recovered_note=note, start_ns=run.start_ns,
                     substructure=run.substructure, timing=run.timing, compensator=run.compensator,
                     opensees=run.opensees, actuators=run.actuators,
                     write_error=(run_end or {}).get("write_error") or None, format_version=run.version,
                     damage=damage)


@dataclass
class _Walked:
    """What one pass over a file's records found."""
    scan: _Scan
    run: _RunMeta
    run_end: dict[str, str] | None
    decoded: _Decoded
    damage: list[dict]
    complete: bool


def _walk(f, path: Path, steps=None) -> _Walked:
    """Every record of the file in order, every chunk decoded (``steps`` as
    for :func:`load`); past a damaged chunk or stretch to the next readable
    record."""
    scan = _Scan(f, path)
    run: _RunMeta | None = None
    run_end: dict[str, str] | None = None
    decoded: _Decoded | None = None
    data_end = False
    damage: list[dict] = []

    def damaged(offset: int, why: str) -> None:
        if damage and damage[-1]["resumed_at"] is None:
            return   # the same stretch goes on: nothing was read since its start
        damage.append({"offset": offset, "first_step": decoded.n_steps if decoded else 0, "resumed_at": None,
                       "why": why})
        if decoded is not None:
            decoded.after_damage = True

    for offset, opcode, length, content in scan.records(lambda op: op in (OP_METADATA, OP_CHUNK)):
        if opcode is None:
            damaged(offset, f"the {length} bytes from byte {offset} are no MCAP records ({content})")
        elif opcode == OP_METADATA:
            try:
                name, meta = parse_metadata(content)
            except (Short, UnicodeDecodeError) as exc:
                damaged(offset, f"the metadata record at byte {offset} is damaged ({exc or 'too short'})")
                continue
            if name == "run" and run is None:
                run = _RunMeta(meta, path)
                decoded = _Decoded(run.layout, steps=steps)
            elif name == "run_end":
                run_end = meta
        elif opcode == OP_CHUNK:
            if decoded is None:
                raise RecordingError(f"{path}: no eadc run metadata before the first "
                                     "chunk")
            framed = _framed(content) and offset not in scan.relengthed
            try:
                decoded.add_chunk(content)
            except (_ChunkError, Short, UnicodeDecodeError) as exc:
                damaged(offset, f"the chunk at byte {offset} is damaged ({exc or 'too short'})")
            else:
                for d in damage:   # the stretch before this chunk ends here
                    if d["resumed_at"] is None:
                        d["resumed_at"] = decoded.chunk_first
                if not framed:
                    damaged(offset, f"the length of the chunk at byte {offset} is damaged")
            if not _framed(content):     # its sizes disagree: the next record begins where resync finds one
                found = scan.resync(offset + 1)
                if found is None:
                    break
                scan.skip_to(found)
        elif opcode == OP_DATA_END:
            data_end = True
            break
    if run is None or decoded is None:
        raise RecordingError(f"{path}: no eadc run metadata (the file holds no \"run\" "
                             "record; it was cut right after it was created, or it is not "
                             "an eadc-lab recording)")
    footer = _has_footer(f, scan.size) is not None
    if footer and not data_end and scan.cut_at is not None:   # a finished file is never cut: damaged
        damaged(scan.cut_at, f"{scan.cut_why} (byte {scan.cut_at}), though the file ends with its footer")
    try:
        total = int((run_end or {}).get("n_steps", ""))
    except ValueError:
        total = None
    for d in damage:   # lost up to the end: the end record says how many steps the run had
        if d["resumed_at"] is None and total is not None and total >= d["first_step"]:
            d["resumed_at"] = total
    complete = data_end and run_end is not None and footer and not damage
    return _Walked(scan, run, run_end, decoded, damage, bool(complete))


def _framed(content: bytes) -> bool:
    """A Chunk record's length agrees with the compressed size it holds:
    the record ends where its length says (only its data is damaged)."""
    try:
        c = Cursor(content)
        c.unpack("<QQQI")
        c.string()
        (clen,) = c.unpack("<Q")
        return c.pos + clen == len(content)
    except (Short, UnicodeDecodeError):
        return False


def damage_note(damage: list[dict], n_read: int, n_events: int) -> str:
    """The damage of a file in a sentence: which steps are lost and why,
    and what could be read around them."""
    parts = []
    for d in damage[:3]:
        first, resumed = d["first_step"], d["resumed_at"]
        if resumed is None:
            lost = f"the steps from step {first} on are lost"
        elif resumed > first:
            lost = f"steps {first}-{resumed - 1} are lost"
        else:
            lost = f"no step is lost there (after step {first})"
        parts.append(f"{d['why']}: {lost}")
    more = f"; and {len(damage) - 3} more damaged stretches" if len(damage) > 3 else ""
    return (f"the file is damaged: {'; '.join(parts)}{more}; the {n_read} readable steps and {n_events} "
            "events around the damage were read")


def _stored_config(tree):
    """The run config a file holds, as a dict: a file written before the
    kind sections became tagged unions holds every kind's fields in each,
    the others' dropped here (``engine.config.drop_other_kinds``), so every
    reader sees one shape."""
    from ..config import drop_other_kinds   # here: reading the steps alone needs no pydantic

    return drop_other_kinds(tree)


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


def summary(path, verify: bool = True) -> dict:
    """What a recordings list shows.

    Returns a dict with ``path``, ``run_id``, ``preset``, ``start_time``,
    ``start_ns``, ``info``, ``config``, ``substructure``, ``timing``,
    ``state``, ``reason``, ``metrics``, ``n_steps``, ``n_events``,
    ``complete``, ``size_bytes``, ``recovered_note``, ``write_error``,
    ``signal_bytes`` (the memory :func:`load` would take for the steps) and,
    for a damaged file, ``damage`` (as ``Recording.damage``), ``first_bad_step``
    and ``end_state`` (the state the run ended with).

    ``verify`` (the default): every chunk is decompressed and checked (its
    CRC, its steps' layout and sequence), one at a time, so a damaged file
    is found: its ``state`` is ``"damaged"``, ``n_steps`` and ``n_events``
    count what can be read, ``recovered_note`` says what is lost.  Without
    it (a caller about to :func:`load` the file anyway) a complete file is
    read through its summary section (a few small reads) and a cut file
    through its record headers; no damage is looked for.  A cut file has
    ``state`` ``"incomplete"``.

    Raises
    ------
    RecordingError
        As :func:`load`.
    """
    path, f = _open(path)
    with f:
        if verify:
            return _summary_verified(f, path)
        scan = _Scan(f, path)
        out = _summary_indexed(f, scan, path)
        if out is None:
            f.seek(0)
            out = _summary_scanned(f, _Scan(f, path), path)
    return out


def _summary_verified(f, path: Path) -> dict:
    """Summary from a walk over every chunk, without keeping any step."""
    walked = _walk(f, path, steps=lambda first, columns: None)
    d = walked.decoded
    out = _summary_dict(path, walked.scan.size, walked.run, walked.run_end, d.n_read, len(d.events),
                        walked.complete)
    if walked.damage:
        out.update(end_state=out["state"], state="damaged", damage=walked.damage,
                   first_bad_step=walked.damage[0]["first_step"],
                   recovered_note=damage_note(walked.damage, d.n_read, len(d.events)))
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
        "compensator": run.compensator, "opensees": run.opensees, "state": state, "reason": reason, "metrics": metrics, "n_steps": n_steps,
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
