"""MCAP recording of a run: the writer, the reader, and recovery of a cut file.

This is the only module that knows the MCAP layout of a run; everyone else
goes through :class:`RecordingWriter`, :func:`load`, :func:`summary` and
:func:`recover`.  The layout (channels, fields, units, metadata records) is
described in ``docs/recording.md``; the loop's telemetry row it maps onto the
channels is ``engine.telemetry.FIELDS``.

Why the writer is hand-made: the stock ``mcap.writer.Writer`` costs 5-9 us
per message and a step publishes up to four messages.  Every per-step
message here is protobuf with ``double`` fields only, written in full, so it
has a fixed byte layout; a block of steps is written into a reused byte
buffer through strided numpy views (a few assignments per channel, whatever
the block length), compressed with zstd in a streaming frame and indexed with
numpy (``bench/bench_recording.py`` measures both writers).  Reading does the
same in reverse: the message data of a whole chunk is viewed as a strided
float64 array, never decoded message by message.

MCAP format: https://mcap.dev/spec (records, little-endian, CRC32 of zlib).
"""
from __future__ import annotations

import json
import math
import os
import struct
import threading
import time
import warnings
import zlib
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import zstandard

from engine import __version__
from engine.jsonable import jsonable
from engine.telemetry import COL, N_FIELDS

__all__ = [
    "RecordingWriter", "Recording", "RecordingError", "RecordingWarning",
    "load", "summary", "recover", "TOPICS", "STATES",
]

FORMAT_VERSION = 1           # of the eadc layout below, stored in the "run" metadata
ZSTD_LEVEL = 1               # fastest level; float data gains little from higher ones
STATES = ("completed", "stopped", "aborted", "failed", "incomplete")
RECOVERED_REASON = "recovered from a cut file"

UNITS = {
    "t": "s", "xg_dd": "m/s^2", "d": "m", "r": "m", "y": "m", "F": "N",
    "tau_hat": "s", "k_hat": "1", "P_y": "m^2", "P_tau": "s^2", "P_k": "1",
    "innovation": "m", "tau_true": "s", "k_true": "1", "a_abs": "m/s^2",
    "x_top": "m", "lateness": "s", "rtt": "s", "t_wall": "s",
}


class RecordingError(ValueError):
    """A recording file cannot be read: not MCAP, cut in its header, or not
    an eadc-lab run.  The message names the file and what is wrong."""


class RecordingWarning(UserWarning):
    """A recording was read only in part (a cut file); the message says how
    much was recovered."""


# --------------------------------------------------------------------------
# MCAP records (https://mcap.dev/spec)

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F
_MESSAGE_HEAD = 31           # opcode 1 + length 8 + channel 2 + sequence 4 + log 8 + publish 8
_FOOTER_LEN = 9 + 20         # the Footer record, opcode and length included


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _string_map(d: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _u16_u64_map(d: dict[int, int]) -> bytes:
    body = b"".join(struct.pack("<HQ", k, v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


class _Cursor:
    """Reads MCAP primitives from a record's content; a short read raises
    ``_Short`` (the caller turns it into a message naming the file)."""

    def __init__(self, data: bytes, pos: int = 0):
        self.data, self.pos = data, pos

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise _Short()
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def unpack(self, fmt: str) -> tuple:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt)))

    def string(self) -> str:
        (n,) = self.unpack("<I")
        return self.take(n).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        (n,) = self.unpack("<I")
        sub = _Cursor(self.take(n))
        out = {}
        while sub.pos < len(sub.data):
            k = sub.string()
            out[k] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        (n,) = self.unpack("<I")
        if n % 10:
            raise _Short()
        body = self.take(n)
        return {k: v for k, v in struct.iter_unpack("<HQ", body)}


class _Short(Exception):
    """A record's content ended before its fields did."""


# --------------------------------------------------------------------------
# Protobuf schema: a google.protobuf.FileDescriptorSet, hand-encoded so the
# product needs no protobuf dependency.  Field numbers are from
# google/protobuf/descriptor.proto.

def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _pb_bytes(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _pb_int(number: int, value: int) -> bytes:
    return _varint(number << 3 | 0) + _varint(value)


def _file_descriptor_set(package: str, message: str, fields: tuple[str, ...]) -> bytes:
    """FileDescriptorSet{file: [FileDescriptorProto{name, package,
    message_type: [DescriptorProto{name, field: [...]}], syntax: "proto3"}]}
    with every field ``optional double <name> = i + 1``."""
    label_optional, type_double = 1, 1
    field_protos = b"".join(
        _pb_bytes(2, _pb_bytes(1, name.encode()) + _pb_int(3, i + 1)
                  + _pb_int(4, label_optional) + _pb_int(5, type_double))
        for i, name in enumerate(fields))
    descriptor = _pb_bytes(1, message.encode()) + field_protos
    file_proto = (_pb_bytes(1, f"{package}/{message.lower()}.proto".encode())
                  + _pb_bytes(2, package.encode())
                  + _pb_bytes(4, descriptor)
                  + _pb_bytes(12, b"proto3"))
    return _pb_bytes(1, file_proto)


EVENT_JSONSCHEMA = {
    "title": "eadc.Event",
    "description": "Something that happened during a run (start, stop, warning, fault).",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "run time of the event, s"},
        "kind": {"type": "string", "description": "what kind of event, e.g. start, stop, warning"},
        "message": {"type": "string", "description": "text for the operator"},
        "values": {"type": "object", "description": "numbers or strings that go with the event"},
    },
    "required": ["t", "kind", "message", "values"],
}


# --------------------------------------------------------------------------
# Channels

@dataclass(frozen=True)
class _StepChannel:
    """A per-step channel: one protobuf message per step, fixed layout."""
    id: int
    topic: str
    message: str             # protobuf message name in package "eadc"
    fields: tuple[str, ...]  # protobuf field i + 1 holds fields[i]

    @property
    def schema_name(self) -> str:
        return f"eadc.{self.message}"

    @property
    def cols(self) -> list[int]:
        return [COL[f] for f in self.fields]

    @property
    def record_size(self) -> int:
        return _MESSAGE_HEAD + 9 * len(self.fields)


SIGNALS = _StepChannel(1, "/eadc/signals", "Signals", ("t", "xg_dd", "d", "r", "y", "F"))
ESTIMATES = _StepChannel(2, "/eadc/estimates", "Estimates", (
    "t", "tau_hat", "k_hat", "P_y", "P_tau", "P_k", "innovation", "tau_true", "k_true"))
SUBSTRUCTURE = _StepChannel(3, "/eadc/substructure", "Substructure", ("t", "a_abs", "x_top"))
TIMING = _StepChannel(4, "/eadc/timing", "Timing", ("t", "lateness", "rtt", "t_wall"))
EVENTS_ID, EVENTS_TOPIC = 5, "/eadc/events"
TOPICS = (SIGNALS.topic, ESTIMATES.topic, SUBSTRUCTURE.topic, TIMING.topic, EVENTS_TOPIC)


def _step_channels(substructure: bool, timing: bool) -> tuple[_StepChannel, ...]:
    return ((SIGNALS, ESTIMATES) + ((SUBSTRUCTURE,) if substructure else ())
            + ((TIMING,) if timing else ()))


class _StepLayout:
    """The bytes of one step: one Message record per active per-step
    channel, back to back.  ``template`` holds every constant byte (opcode,
    record length, channel id, protobuf tags); the rest is sequence,
    log_time, publish_time and the doubles."""

    def __init__(self, channels: tuple[_StepChannel, ...]):
        self.channels = channels
        self.offsets = []
        pos = 0
        for ch in channels:
            self.offsets.append(pos)
            pos += ch.record_size
        self.size = pos
        template = np.zeros(self.size, np.uint8)
        variable = np.zeros(self.size, bool)
        for ch, o in zip(channels, self.offsets):
            head = struct.pack("<BQH", OP_MESSAGE, ch.record_size - 9, ch.id)
            template[o:o + 11] = np.frombuffer(head, np.uint8)
            variable[o + 11:o + _MESSAGE_HEAD] = True
            for i in range(len(ch.fields)):
                p = o + _MESSAGE_HEAD + 9 * i
                template[p] = (i + 1) << 3 | 1      # wire type 1: 64-bit
                variable[p + 1:p + 9] = True
        self.template = template
        self.const_idx = np.flatnonzero(~variable)
        self.const_bytes = template[self.const_idx]
        self._buf = np.empty((0, self.size), np.uint8)

    # -- writing
    def encode(self, rows: np.ndarray, first_step: int, log_time: np.ndarray) -> memoryview:
        """The bytes of ``len(rows)`` steps (a view of a reused buffer, valid
        until the next call)."""
        n = len(rows)
        if len(self._buf) < n:
            self._buf = np.tile(self.template, (max(n, 2 * len(self._buf)), 1))
        buf = self._buf
        S = self.size
        seq = (np.arange(first_step, first_step + n, dtype=np.uint64) & 0xFFFFFFFF).astype("<u4")
        times = log_time.astype("<u8")[:, None]
        for ch, o in zip(self.channels, self.offsets):
            np.ndarray((n,), "<u4", buf, o + 11, (S,))[:] = seq
            np.ndarray((n, 2), "<u8", buf, o + 15, (S, 8))[:] = times
            np.ndarray((n, len(ch.fields)), "<f8", buf, o + _MESSAGE_HEAD + 1, (S, 9))[:] = \
                rows[:, ch.cols]
        return memoryview(buf[:n]).cast("B")

    # -- reading
    def count_steps(self, chunk: np.ndarray, pos: int) -> int:
        """How many well-formed steps follow one another from ``pos``."""
        S = self.size
        most = (len(chunk) - pos) // S
        done, window = 0, 256
        while done < most:
            stop = min(most, done + window)
            block = chunk[pos + done * S:pos + stop * S].reshape(stop - done, S)
            ok = (block[:, self.const_idx] == self.const_bytes).all(axis=1)
            if not ok.all():
                return done + int(np.argmin(ok))
            done, window = stop, window * 2
        return most

    def views(self, chunk: bytes, pos: int, m: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """Sequence numbers of the first channel and, per channel, an (m, n
        fields) float64 view of ``m`` steps starting at ``pos``."""
        S = self.size
        seq = np.ndarray((m,), "<u4", chunk, pos + self.offsets[0] + 11, (S,))
        values = [np.ndarray((m, len(ch.fields)), "<f8", chunk, pos + o + _MESSAGE_HEAD + 1, (S, 9))
                  for ch, o in zip(self.channels, self.offsets)]
        return seq, values


# --------------------------------------------------------------------------
# JSON for metadata and events: strict JSON (no NaN), numpy-friendly.

def _dumps(x: Any) -> str:
    return json.dumps(jsonable(x), allow_nan=False, separators=(",", ":"))


def _iso(ns: int) -> str:
    sec, rem = divmod(int(ns), 10**9)
    t = datetime.fromtimestamp(sec, timezone.utc) + timedelta(microseconds=rem // 1000)
    return t.isoformat()


def _run_metadata(run_id: str, config: dict, info: dict, substructure: bool,
                  timing: bool, start_ns: int) -> dict[str, str]:
    """The "run" Metadata record.  ``info`` and ``config`` are stored whole
    as JSON; the keys a recordings list shows are also stored flat."""
    return {
        "format": "eadc-lab",
        "format_version": str(FORMAT_VERSION),
        "run_id": run_id,
        "preset": str(info.get("preset", "")),
        "version": str(info.get("version", "")),
        "rig": str(info.get("rig", "")),
        "excitation": str(info.get("excitation", "")),
        "start_time": _iso(start_ns),
        "start_ns": str(start_ns),
        "substructure": "true" if substructure else "false",
        "timing": "true" if timing else "false",
        "config": _dumps(config),
        "info": _dumps(info),
    }


# --------------------------------------------------------------------------
# Writer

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
    chunk_bytes : int
        Close the chunk being filled once it holds this many uncompressed bytes.

    Header, schemas, channels and the "run" metadata are on disk when the
    constructor returns.  Use from one thread at a time (calls are also
    serialised by a lock, so ``flush`` may come from a timer thread).  As a
    context manager, an escaping exception closes the file with state
    ``"failed"``; a normal exit without ``close`` closes it as ``"completed"``.
    """

    def __init__(self, path, *, run_id: str, config: dict, info: dict, substructure: bool,
                 timing: bool, start_ns: int | None = None, chunk_seconds: float = 1.0,
                 chunk_bytes: int = 4 << 20):
        self.path = Path(path)
        self.run_id = run_id
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.chunk_seconds = float(chunk_seconds)
        self.chunk_bytes = int(chunk_bytes)
        self.n_steps = 0
        self.n_events = 0
        self.closed = False
        self._layout = _StepLayout(_step_channels(substructure, timing))
        self._lock = threading.RLock()
        self._cctx = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._chunk: _OpenChunk | None = None
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts = {ch.id: 0 for ch in self._layout.channels} | {EVENTS_ID: 0}
        self._time_range: list[int] = []     # [first log_time, last log_time]
        self._data_crc = 0
        self._pos = 0
        info = {"version": __version__, **info}
        try:
            self._f = open(self.path, "xb")
        except FileExistsError:
            raise FileExistsError(f"{self.path}: a recording by that name exists already; "
                                  "refusing to overwrite it") from None
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _string("") + _string(f"eadc-lab {__version__}")))
        self._schemas = self._schema_records()
        self._channels = self._channel_records()
        for rec in self._schemas + self._channels:
            self._write(rec)
        self._write_metadata("run", _run_metadata(run_id, config, info, substructure, timing,
                                                  self.start_ns))
        self._f.flush()

    # -- records written once
    def _schema_records(self) -> list[bytes]:
        out = [_record(OP_SCHEMA, struct.pack("<H", ch.id) + _string(ch.schema_name)
                       + _string("protobuf")
                       + _bytes32(_file_descriptor_set("eadc", ch.message, ch.fields)))
               for ch in self._layout.channels]
        out.append(_record(OP_SCHEMA, struct.pack("<H", EVENTS_ID) + _string("eadc.Event")
                           + _string("jsonschema")
                           + _bytes32(json.dumps(EVENT_JSONSCHEMA).encode())))
        return out

    def _channel_records(self) -> list[bytes]:
        out = [_record(OP_CHANNEL, struct.pack("<HH", ch.id, ch.id) + _string(ch.topic)
                       + _string("protobuf")
                       + _string_map({"units": json.dumps({f: UNITS[f] for f in ch.fields})}))
               for ch in self._layout.channels]
        out.append(_record(OP_CHANNEL, struct.pack("<HH", EVENTS_ID, EVENTS_ID)
                           + _string(EVENTS_TOPIC) + _string("json") + _string_map({})))
        return out

    # -- file output
    def _write(self, b) -> None:
        self._f.write(b)
        self._data_crc = zlib.crc32(b, self._data_crc)
        self._pos += len(b)

    def _write_metadata(self, name: str, meta: dict[str, str]) -> None:
        rec = _record(OP_METADATA, _string(name) + _string_map(meta))
        self._metadata_indexes.append(_record(
            OP_METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)) + _string(name)))
        self._write(rec)

    # -- public API
    def write_block(self, rows: np.ndarray) -> None:
        """Record ``len(rows)`` steps: a (n, N_FIELDS) float64 array in the
        column order of ``engine.telemetry.FIELDS``."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != N_FIELDS:
            raise ValueError(f"write_block wants rows of shape (n, {N_FIELDS}) in the order of "
                             f"engine.telemetry.FIELDS, got shape {rows.shape}")
        if len(rows) == 0:
            return
        t = rows[:, COL["t"]]
        if not np.isfinite(t).all():
            raise ValueError("write_block: column t holds NaN or inf; every step needs its time")
        log_time = self.start_ns + np.rint(t * 1e9).astype(np.int64)
        if log_time.min() < 0:
            raise ValueError("write_block: t lies before the Unix epoch (start_ns + t < 0)")
        with self._lock:
            self._check_open()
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

    def write_event(self, t: float, kind: str, message: str, values: dict | None = None) -> None:
        """Record an event on ``/eadc/events`` at run time ``t`` (s)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"write_event: t must be a finite time in s, got {t}")
        data = _dumps({"t": t, "kind": str(kind), "message": str(message),
                       "values": values or {}}).encode()
        log_time = self.start_ns + round(t * 1e9)
        if log_time < 0:
            raise ValueError("write_event: t lies before the Unix epoch (start_ns + t < 0)")
        with self._lock:
            self._check_open()
            chunk = self._open_chunk()
            rec = _record(OP_MESSAGE, struct.pack("<HIQQ", EVENTS_ID, self.n_events & 0xFFFFFFFF,
                                                  log_time, log_time) + data)
            chunk.events.append((log_time, chunk.size))
            chunk.add(rec, log_time, log_time)
            self.n_events += 1
            self._counts[EVENTS_ID] += 1
            if chunk.size >= self.chunk_bytes:
                self._close_chunk()
            self._close_chunk_if_old()

    def flush(self) -> None:
        """Close the chunk being filled and push it to the file (the OS holds
        it from then on: a killed process does not lose it)."""
        with self._lock:
            if not self.closed:
                self._close_chunk()
                self._f.flush()

    def tick(self) -> None:
        """Close the chunk being filled if it is older than ``chunk_seconds``:
        the owner calls this when nothing new arrives, so that a stalled run
        still has its last second on disk."""
        with self._lock:
            if not self.closed:
                self._close_chunk_if_old()

    def close(self, state: str, reason: str | None = None, metrics: dict | None = None) -> None:
        """Finish the file: last chunk, "run_end" metadata, summary, footer.
        ``state`` is one of ``STATES``.  A second call does nothing."""
        self._finish(state, reason, metrics, {})

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None:
            self.close("failed", str(exc) or exc_type.__name__)
        else:
            self.close("completed")
        return False

    # -- chunks
    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError(f"{self.path}: the recording is closed")

    def _open_chunk(self) -> "_OpenChunk":
        if self._chunk is None:
            self._chunk = _OpenChunk(self._cctx.compressobj())
        return self._chunk

    def _add_steps(self, chunk: "_OpenChunk", rows: np.ndarray, log_time: np.ndarray) -> None:
        data = self._layout.encode(rows, self.n_steps, log_time)
        chunk.steps.append((chunk.size, log_time.astype("<u8")))
        chunk.add(data, int(log_time.min()), int(log_time.max()))
        self.n_steps += len(rows)
        for ch in self._layout.channels:
            self._counts[ch.id] += len(rows)

    def _close_chunk_if_old(self) -> None:
        c = self._chunk
        if c is not None and time.monotonic() - c.opened >= self.chunk_seconds:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Compress, write the Chunk record and its MessageIndex records."""
        c, self._chunk = self._chunk, None
        if c is None or c.size == 0:
            return
        compressed = c.parts + [c.zobj.flush()]
        clen = sum(len(p) for p in compressed)
        head = struct.pack("<QQQI", c.t_min, c.t_max, c.size, c.crc) + _string("zstd") \
            + struct.pack("<Q", clen)
        chunk_start = self._pos
        self._write(struct.pack("<BQ", OP_CHUNK, len(head) + clen) + head)
        for p in compressed:
            self._write(p)
        chunk_len = self._pos - chunk_start
        # MessageIndex: (log_time, offset in the uncompressed records) per message.
        index_offsets: dict[int, int] = {}
        index_start = self._pos
        S = self._layout.size
        if c.steps:
            n = sum(len(ts) for _, ts in c.steps)
            times = np.concatenate([ts for _, ts in c.steps])
            base = np.concatenate([p + S * np.arange(len(ts), dtype="<u8") for p, ts in c.steps])
            for ch, o in zip(self._layout.channels, self._layout.offsets):
                entries = np.empty((n, 2), "<u8")
                entries[:, 0] = times
                entries[:, 1] = base + o
                index_offsets[ch.id] = self._pos
                self._write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", ch.id, 16 * n)
                                    + entries.tobytes()))
        if c.events:
            index_offsets[EVENTS_ID] = self._pos
            body = b"".join(struct.pack("<QQ", ts, off) for ts, off in c.events)
            self._write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", EVENTS_ID, len(body)) + body))
        self._chunk_indexes.append(_record(
            OP_CHUNK_INDEX,
            struct.pack("<QQQQ", c.t_min, c.t_max, chunk_start, chunk_len)
            + _u16_u64_map(index_offsets)
            + struct.pack("<Q", self._pos - index_start) + _string("zstd")
            + struct.pack("<QQ", clen, c.size)))
        if self._time_range:
            self._time_range = [min(self._time_range[0], c.t_min),
                                max(self._time_range[1], c.t_max)]
        else:
            self._time_range = [c.t_min, c.t_max]
        self._f.flush()

    # -- end of file
    def _finish(self, state: str, reason: str | None, metrics: dict | None,
                extra: dict[str, str]) -> None:
        if state not in STATES:
            raise ValueError(f"close: state must be one of {', '.join(STATES)}, got {state!r}")
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._close_chunk()
                end_ns = time.time_ns()
                self._write_metadata("run_end", {
                    "state": state,
                    "reason": "" if reason is None else str(reason),
                    "metrics": _dumps(metrics or {}),
                    "n_steps": str(self.n_steps),
                    "n_events": str(self.n_events),
                    "end_time": _iso(end_ns),
                    "end_ns": str(end_ns),
                    **extra,
                })
                self._write(_record(OP_DATA_END, struct.pack("<I", self._data_crc)))
                self._write_summary()
                self._f.flush()
                os.fsync(self._f.fileno())
            finally:
                self._f.close()

    def _write_summary(self) -> None:
        first, last = self._time_range or [0, 0]
        statistics = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", sum(self._counts.values()), len(self._schemas), len(self._channels), 0,
            len(self._metadata_indexes), len(self._chunk_indexes), first, last)
            + _u16_u64_map(self._counts))
        groups = [(OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                  (OP_STATISTICS, [statistics]), (OP_CHUNK_INDEX, self._chunk_indexes),
                  (OP_METADATA_INDEX, self._metadata_indexes)]
        summary_start = self._pos
        crc = 0
        offsets = []
        for opcode, records in groups:
            if not records:
                continue
            start = self._pos
            for rec in records:
                crc = zlib.crc32(rec, crc)
                self._write(rec)
            offsets.append(_record(OP_SUMMARY_OFFSET,
                                   struct.pack("<BQQ", opcode, start, self._pos - start)))
        summary_offset_start = self._pos
        for rec in offsets:
            crc = zlib.crc32(rec, crc)
            self._write(rec)
        footer = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer, crc)
        self._write(footer + struct.pack("<I", crc) + MAGIC)


def _bytes32(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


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
        self.steps: list[tuple[int, np.ndarray]] = []   # (offset, log_times) per block
        self.events: list[tuple[int, int]] = []         # (log_time, offset)
        self.opened = time.monotonic()

    def add(self, data, t_min: int, t_max: int) -> None:
        out = self.zobj.compress(data)
        if out:
            self.parts.append(out)
        self.crc = zlib.crc32(data, self.crc)
        self.size += len(data)
        self.t_min = min(self.t_min, t_min)
        self.t_max = max(self.t_max, t_max)


# --------------------------------------------------------------------------
# Reading

@dataclass
class Recording:
    """A run read back from its MCAP file.

    ``signals`` maps field names of ``engine.telemetry.FIELDS`` to float64
    arrays of length ``n_steps``; fields of channels the run did not record
    (substructure, timing) are absent.  ``state`` is the one the writer
    closed with, or ``"incomplete"`` for a cut file.  ``complete`` says the
    file has its end record, summary and footer.  ``recovered_note`` says how
    a cut file was read or recovered (None for an intact run).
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


def _parse_metadata(content: bytes) -> tuple[str, dict[str, str]]:
    c = _Cursor(content)
    return c.string(), c.string_map()


def _has_footer(f, size: int) -> tuple[int, int] | None:
    """(summary_start, summary_offset_start) if the file ends with a Footer
    and the magic, else None."""
    if size < 2 * len(MAGIC) + _FOOTER_LEN:
        return None
    f.seek(size - len(MAGIC) - _FOOTER_LEN)
    tail = f.read(_FOOTER_LEN + len(MAGIC))
    if tail[-len(MAGIC):] != MAGIC:
        return None
    opcode, length, s_start, so_start, _crc = struct.unpack("<BQQQI", tail[:_FOOTER_LEN])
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
        if version != str(FORMAT_VERSION):
            raise RecordingError(f"{path}: recording layout version {version!r} is not the "
                                 f"one this eadc-lab reads ({FORMAT_VERSION}); use a matching "
                                 "eadc-lab version")
        try:
            self.run_id = meta["run_id"]
            self.start_ns = int(meta["start_ns"])
            self.substructure = meta["substructure"] == "true"
            self.timing = meta["timing"] == "true"
            self.config = json.loads(meta["config"])
            self.info = json.loads(meta["info"])
        except (KeyError, ValueError) as exc:
            raise RecordingError(f"{path}: the \"run\" metadata is damaged ({exc})") from None
        self.start_time = meta.get("start_time", "")
        self.layout = _StepLayout(_step_channels(self.substructure, self.timing))


class _ChunkError(Exception):
    """A Chunk record whose contents cannot be decoded."""


def _decompress(content: bytes) -> bytes:
    c = _Cursor(content)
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

    def __init__(self, layout: _StepLayout, first_step: int = 0):
        self.layout = layout
        self.values: list[list[np.ndarray]] = []     # per segment, one (m, nf) per channel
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
        values, events = [], []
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
                    n += m
                    pos += m * layout.size
                    continue
                if channel == EVENTS_ID:
                    try:
                        events.append(json.loads(data[pos + _MESSAGE_HEAD:end]))
                    except ValueError as exc:
                        raise _ChunkError(f"event at chunk offset {pos}: {exc}") from None
                else:
                    raise _ChunkError(f"message on unexpected channel {channel} at chunk "
                                      f"offset {pos}")
            pos = end
        self.values.extend(values)
        self.events.extend(events)
        self.n_steps = n
        self.chunks += 1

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


def load(path) -> Recording:
    """Read a recording: every step and event, the run's configuration and
    its end state.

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
                    name, meta = _parse_metadata(content)
                    if name == "run" and run is None:
                        run = _RunMeta(meta, path)
                        decoded = _Decoded(run.layout)
                    elif name == "run_end":
                        run_end = meta
                elif opcode == OP_CHUNK:
                    if decoded is None:
                        raise RecordingError(f"{path}: no eadc run metadata before the first "
                                             "chunk")
                    try:
                        decoded.add_chunk(content)
                    except (_ChunkError, _Short) as exc:
                        damaged = f"the chunk at byte {offset} is damaged ({exc})"
                        break
                elif opcode == OP_DATA_END:
                    data_end = True
                    break
        except (_Short, UnicodeDecodeError) as exc:
            damaged = f"a record near byte {scan.pos} is damaged ({exc or 'too short'})"
        if run is None or decoded is None:
            raise RecordingError(f"{path}: no eadc run metadata (the file holds no \"run\" "
                                 "record; it was cut right after it was created, or it is not "
                                 "an eadc-lab recording)")
        complete = data_end and run_end is not None and _has_footer(f, scan.size) is not None \
            and not damaged
        signals = decoded.signals(path)

    note = None
    if complete:
        state = run_end.get("state", "incomplete")
        reason = run_end.get("reason") or None
        note = run_end.get("recovered_note") or None
    else:
        why = damaged or (f"{scan.cut_why} (byte {scan.cut_at} of {scan.size})"
                          if scan.cut_at is not None else "it has no summary or footer")
        if run_end is not None:
            state = run_end.get("state", "incomplete")
            reason = run_end.get("reason") or None
            note = (f"the file is cut after its end record: {why}; all {decoded.n_steps} "
                    "steps were read")
        else:
            state, reason = "incomplete", None
            note = (f"the file is cut: {why}; recovered {decoded.n_steps} steps and "
                    f"{len(decoded.events)} events from {decoded.chunks} complete chunks; "
                    "the run has no end record")
        warnings.warn(f"{path}: {note}. `eadc recover {path}` rewrites it as a complete file.",
                      RecordingWarning, stacklevel=2)
    metrics = {}
    if run_end is not None:
        try:
            metrics = json.loads(run_end.get("metrics", "{}"))
        except ValueError:
            metrics = {}
    return Recording(path=path, run_id=run.run_id, info=run.info, config=run.config,
                     signals=signals, events=decoded.events, state=state, reason=reason,
                     metrics=metrics, n_steps=decoded.n_steps, complete=bool(complete),
                     recovered_note=note, start_ns=run.start_ns,
                     substructure=run.substructure, timing=run.timing)


def summary(path) -> dict:
    """What a recordings list shows, without decoding the per-step data.

    Returns a dict with ``path``, ``run_id``, ``preset``, ``start_time``,
    ``start_ns``, ``info``, ``config``, ``substructure``, ``timing``,
    ``state``, ``reason``, ``metrics``, ``n_steps``, ``n_events``,
    ``complete``, ``size_bytes`` and ``recovered_note``.  A complete file is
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


def _summary_dict(path: Path, size: int, run: _RunMeta, run_end: dict[str, str] | None,
                  n_steps: int, n_events: int, complete: bool) -> dict:
    metrics, state, reason, note = {}, "incomplete", None, None
    if run_end is not None:
        state = run_end.get("state", "incomplete")
        reason = run_end.get("reason") or None
        note = run_end.get("recovered_note") or None
        try:
            metrics = json.loads(run_end.get("metrics", "{}"))
        except ValueError:
            pass
    if not complete and note is None:
        note = f"the file is cut; {n_steps} steps can be recovered"
    return {
        "path": str(path), "run_id": run.run_id, "preset": run.info.get("preset"),
        "start_time": run.start_time, "start_ns": run.start_ns, "info": run.info,
        "config": run.config, "substructure": run.substructure, "timing": run.timing,
        "state": state, "reason": reason, "metrics": metrics, "n_steps": n_steps,
        "n_events": n_events, "complete": complete, "size_bytes": size,
        "recovered_note": note,
    }


def _summary_indexed(f, scan: _Scan, path: Path) -> dict | None:
    """Summary through the footer and summary section; None if the file has
    none or it does not add up."""
    ends = _has_footer(f, scan.size)
    if ends is None or ends[0] == 0:
        return None
    s_start, so_start = ends
    s_end = so_start or scan.size - len(MAGIC) - _FOOTER_LEN
    if not len(MAGIC) <= s_start <= s_end:
        return None
    f.seek(s_start)
    body = f.read(s_end - s_start)
    counts: dict[int, int] | None = None
    meta_at: dict[str, tuple[int, int]] = {}
    try:
        c = _Cursor(body)
        while c.pos < len(body):
            opcode, length = c.unpack("<BQ")
            rec = _Cursor(c.take(length))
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
            c = _Cursor(f.read(ln))
            opcode, length = c.unpack("<BQ")
            if opcode != OP_METADATA:
                return None
            got, meta = _parse_metadata(c.take(length))
            if got != name:
                return None
            records[name] = meta
    except (_Short, KeyError, UnicodeDecodeError):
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
                name, meta = _parse_metadata(content)
                if name == "run" and run is None:
                    run = _RunMeta(meta, path)
                elif name == "run_end":
                    run_end = meta
            elif opcode == OP_DATA_END:
                data_end = True
                break
    except (_Short, struct.error, UnicodeDecodeError):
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
        except (_ChunkError, _Short):
            break
        n_steps = d.n_steps
        n_events += len(d.events)
    complete = data_end and run_end is not None and _has_footer(f, scan.size) is not None
    return _summary_dict(path, scan.size, run, run_end, n_steps, n_events, complete)


# --------------------------------------------------------------------------
# Recovery

def recover(path, out=None) -> Path:
    """Rewrite a cut recording as a complete one.

    Every recovered step and event is kept; the end record says state
    ``"incomplete"``, reason ``"recovered from a cut file"`` (a file cut after
    its end record keeps the state it had).  By default the file is replaced
    atomically and the original kept beside it as ``<name>.cut``; with
    ``out`` the result goes there and the original is left alone.

    Raises
    ------
    RecordingError
        The file is complete already (nothing to recover), or unreadable.
    """
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        rec = load(path)
    if rec.complete:
        raise RecordingError(f"{path}: the recording is complete; recover only rewrites cut "
                             "files and leaves complete ones alone")
    in_place = out is None or Path(out).resolve() == path.resolve()
    target = path if in_place else Path(out)
    keep = path.with_name(path.name + ".cut")
    if not in_place and target.exists():
        raise RecordingError(f"{target}: exists already; recover does not overwrite it")
    if in_place and keep.exists():
        raise RecordingError(f"{path}: {keep.name} exists already (an earlier recovery?); move "
                             "it away first")
    tmp = target.with_name(f".{target.name}.recovering-{os.getpid()}")
    try:
        _rewrite(rec, tmp, original=path.name)
        if in_place:
            try:
                os.link(path, keep)
            except OSError:
                import shutil
                shutil.copy2(path, keep)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def _rewrite(rec: Recording, tmp: Path, original: str) -> None:
    w = RecordingWriter(tmp, run_id=rec.run_id, config=rec.config, info=rec.info,
                        substructure=rec.substructure, timing=rec.timing, start_ns=rec.start_ns,
                        chunk_seconds=math.inf)
    rows = np.zeros((rec.n_steps, N_FIELDS))
    for name, values in rec.signals.items():
        rows[:, COL[name]] = values
    t = rows[:, COL["t"]]
    done = 0
    for ev in rec.events:
        upto = max(done, int(np.searchsorted(t, ev["t"], side="right")))
        w.write_block(rows[done:upto])
        done = upto
        w.write_event(ev["t"], ev["kind"], ev["message"], ev.get("values"))
    w.write_block(rows[done:])
    cut_after_end = rec.state != "incomplete"
    note = (f"recovered {rec.n_steps} steps and {len(rec.events)} events from the complete "
            f"chunks of the cut file {original}; "
            + ("its end record was intact" if cut_after_end else "the run has no end record"))
    w._finish(rec.state if cut_after_end else "incomplete",
              rec.reason if cut_after_end else RECOVERED_REASON,
              rec.metrics, {"recovered_note": note})
