"""The MCAP layout of a run: records, schemas, channels, the fixed byte
layout of one step and the "run" metadata.

The writer (``writer``), the reader (``reader``) and recovery (``recover``)
all speak through this module; ``docs/recording.md`` describes what it
defines.  MCAP format: https://mcap.dev/spec (records, little-endian, CRC32
of zlib).
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

import numpy as np

from engine.jsonable import jsonable
from engine.telemetry import COL

FORMAT_VERSION = 3
"""Of the eadc layout below, stored in the "run" metadata.  2: ``t_wall`` on
``/eadc/timing``; 1 (still read): the timing channel without it."""
READABLE_VERSIONS = (1, 2, 3)
ZSTD_LEVEL = 1               # fastest level; float data gains little from higher ones
STATES = ("completed", "stopped", "aborted", "failed", "incomplete")
RECOVERED_REASON = "recovered from a cut file"

UNITS = {
    "t": "s", "xg_dd": "m/s^2", "d": "m", "r": "m", "y": "m", "F": "N",
    "tau_hat": "s", "k_hat": "1", "P_y": "m^2", "P_tau": "s^2", "P_k": "1",
    "innovation": "m", "tau_true": "s", "k_true": "1", "a_abs": "m/s^2",
    "x_top": "m", "lateness": "s", "rtt": "s", "t_wall": "s", "a0": "1", "a1": "s", "a2": "s^2",
    "guards": "1", "tau_c": "s", "k_c": "1", "stability_margin": "1",
    "target": "m", "analysis_step": "1", "analysis_t": "s",
    "d_2": "m", "r_2": "m", "y_2": "m", "F_2": "N", "tau_hat_2": "s", "k_hat_2": "1",
    "X_target": "m", "theta_target": "rad", "X": "m", "theta": "rad",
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
MESSAGE_HEAD = 31            # opcode 1 + length 8 + channel 2 + sequence 4 + log 8 + publish 8
FOOTER_LEN = 9 + 20          # the Footer record, opcode and length included


def pack_string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def pack_bytes(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def pack_string_map(d: dict[str, str]) -> bytes:
    body = b"".join(pack_string(k) + pack_string(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def pack_u16_u64_map(d: dict[int, int]) -> bytes:
    body = b"".join(struct.pack("<HQ", k, v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


class Cursor:
    """Reads MCAP primitives from a record's content; a short read raises
    ``Short`` (the caller turns it into a message naming the file)."""

    def __init__(self, data: bytes, pos: int = 0):
        self.data, self.pos = data, pos

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise Short()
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
        sub = Cursor(self.take(n))
        out = {}
        while sub.pos < len(sub.data):
            k = sub.string()
            out[k] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        (n,) = self.unpack("<I")
        if n % 10:
            raise Short()
        body = self.take(n)
        return {k: v for k, v in struct.iter_unpack("<HQ", body)}


class Short(Exception):
    """A record's content ended before its fields did."""


def parse_metadata(content: bytes) -> tuple[str, dict[str, str]]:
    c = Cursor(content)
    return c.string(), c.string_map()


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


def file_descriptor_set(package: str, message: str, fields: tuple[str, ...]) -> bytes:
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
        "severity": {"type": "string", "enum": ["info", "warning", "alarm"],
                     "description": "info: as planned; warning: needs the operator's eye; alarm: the test ends "
                     "for a fault"},
    },
    "required": ["t", "kind", "message", "values"],
}


# --------------------------------------------------------------------------
# Channels

@dataclass(frozen=True)
class StepChannel:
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
        return MESSAGE_HEAD + 9 * len(self.fields)


SIGNALS = StepChannel(1, "/eadc/signals", "Signals", ("t", "xg_dd", "d", "r", "y", "F"))
ESTIMATES = StepChannel(2, "/eadc/estimates", "Estimates", (
    "t", "tau_hat", "k_hat", "P_y", "P_tau", "P_k", "innovation", "tau_true", "k_true",
    "tau_c", "k_c", "guards", "stability_margin"))
# format_version 1 and 2: before the compensator's own tau and k, the guards and the margin
ESTIMATES_V2 = StepChannel(2, "/eadc/estimates", "Estimates", (
    "t", "tau_hat", "k_hat", "P_y", "P_tau", "P_k", "innovation", "tau_true", "k_true"))
SUBSTRUCTURE = StepChannel(3, "/eadc/substructure", "Substructure", ("t", "a_abs", "x_top"))
TIMING = StepChannel(4, "/eadc/timing", "Timing", ("t", "lateness", "rtt", "t_wall"))
TIMING_V1 = StepChannel(4, "/eadc/timing", "Timing", ("t", "lateness", "rtt"))  # format_version 1
EVENTS_ID, EVENTS_TOPIC = 5, "/eadc/events"
COMPENSATOR = StepChannel(6, "/eadc/compensator", "Compensator", ("t", "a0", "a1", "a2"))  # ATS coefficients
# an OpenSees run (substructure.kind = opensees): the target each step heads for, its analysis step and time
OPENSEES = StepChannel(7, "/eadc/opensees", "OpenSees", ("t", "target", "analysis_step", "analysis_t"))
# a run with two actuators (rig.kind = marths): actuator 2's signals and estimates (actuator 1's are on
# /eadc/signals and /eadc/estimates), and the specimen's DOFs, asked for and imposed
ACTUATOR_2 = StepChannel(8, "/eadc/actuator2", "Actuator2", ("t", "d_2", "r_2", "y_2", "F_2", "tau_hat_2",
                                                            "k_hat_2"))
DOFS = StepChannel(9, "/eadc/dofs", "Dofs", ("t", "X_target", "theta_target", "X", "theta"))
TOPICS = (SIGNALS.topic, ESTIMATES.topic, SUBSTRUCTURE.topic, TIMING.topic, EVENTS_TOPIC, COMPENSATOR.topic,
          OPENSEES.topic, ACTUATOR_2.topic, DOFS.topic)


def step_channels(substructure: bool, timing: bool, version: int = FORMAT_VERSION,
                  compensator: bool = False, opensees: bool = False,
                  actuators: int = 1) -> tuple[StepChannel, ...]:
    """The per-step channels of a run, in the order of a step's messages:
    signals, estimates, then the substructure's, the timing, the
    compensator's coefficients (an ATS compensator), OpenSees' targets
    (an OpenSees run) and actuator 2's and the DOFs' (two actuators) where
    the run has them."""
    timing_channel = TIMING if version >= 2 else TIMING_V1
    estimates = ESTIMATES if version >= 3 else ESTIMATES_V2
    return ((SIGNALS, estimates) + ((SUBSTRUCTURE,) if substructure else ())
            + ((timing_channel,) if timing else ()) + ((COMPENSATOR,) if compensator else ())
            + ((OPENSEES,) if opensees else ()) + ((ACTUATOR_2, DOFS) if actuators > 1 else ()))


def schema_records(channels: tuple[StepChannel, ...]) -> list[bytes]:
    """Schema records: a protobuf FileDescriptorSet per step channel, the
    JSON schema of the events."""
    out = [record(OP_SCHEMA, struct.pack("<H", ch.id) + pack_string(ch.schema_name) + pack_string("protobuf")
                  + pack_bytes(file_descriptor_set("eadc", ch.message, ch.fields)))
           for ch in channels]
    out.append(record(OP_SCHEMA, struct.pack("<H", EVENTS_ID) + pack_string("eadc.Event")
                      + pack_string("jsonschema") + pack_bytes(json.dumps(EVENT_JSONSCHEMA).encode())))
    return out


def channel_records(channels: tuple[StepChannel, ...]) -> list[bytes]:
    """Channel records, each step channel with its fields' units."""
    out = [record(OP_CHANNEL, struct.pack("<HH", ch.id, ch.id) + pack_string(ch.topic) + pack_string("protobuf")
                  + pack_string_map({"units": json.dumps({f: UNITS[f] for f in ch.fields})}))
           for ch in channels]
    out.append(record(OP_CHANNEL, struct.pack("<HH", EVENTS_ID, EVENTS_ID) + pack_string(EVENTS_TOPIC)
                      + pack_string("json") + pack_string_map({})))
    return out


class StepLayout:
    """The bytes of one step: one Message record per active per-step
    channel, back to back.  ``template`` holds every constant byte (opcode,
    record length, channel id, protobuf tags); the rest is sequence,
    log_time, publish_time and the doubles."""

    def __init__(self, channels: tuple[StepChannel, ...]):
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
            variable[o + 11:o + MESSAGE_HEAD] = True
            for i in range(len(ch.fields)):
                p = o + MESSAGE_HEAD + 9 * i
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
            np.ndarray((n, len(ch.fields)), "<f8", buf, o + MESSAGE_HEAD + 1, (S, 9))[:] = \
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
        values = [np.ndarray((m, len(ch.fields)), "<f8", chunk, pos + o + MESSAGE_HEAD + 1, (S, 9))
                  for ch, o in zip(self.channels, self.offsets)]
        return seq, values


# --------------------------------------------------------------------------
# JSON for metadata and events: strict JSON (no NaN), numpy-friendly.

def dumps(x: Any) -> str:
    return json.dumps(jsonable(x), allow_nan=False, separators=(",", ":"))


def iso(ns: int) -> str:
    sec, rem = divmod(int(ns), 10**9)
    t = datetime.fromtimestamp(sec, timezone.utc) + timedelta(microseconds=rem // 1000)
    return t.isoformat()


def run_metadata(run_id: str, config: dict, info: dict, substructure: bool,
                 timing: bool, start_ns: int, compensator: bool = False, opensees: bool = False,
                 actuators: int = 1) -> dict[str, str]:
    """The "run" Metadata record.  ``info`` and ``config`` are stored whole
    as JSON; the keys a recordings list shows are also stored flat.
    ``actuators`` is written only when above 1, so a one-actuator run's
    file is what it was."""
    extra = {"actuators": str(actuators)} if actuators > 1 else {}
    return {
        "format": "eadc-lab",
        "format_version": str(FORMAT_VERSION),
        "run_id": run_id,
        "preset": str(info.get("preset", "")),
        "version": str(info.get("version", "")),
        "rig": str(info.get("rig", "")),
        "excitation": str(info.get("excitation", "")),
        "start_time": iso(start_ns),
        "start_ns": str(start_ns),
        "substructure": "true" if substructure else "false",
        "timing": "true" if timing else "false",
        "compensator": "true" if compensator else "false",
        "opensees": "true" if opensees else "false",
        **extra,
        "config": dumps(config),
        "info": dumps(info),
    }
