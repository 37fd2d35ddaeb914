"""A recording exported to the tools a lab analyses with: Parquet, CSV,
MATLAB (v5 ``.mat``) and HDF5 (``.h5``).

One table of the steps (one column per field, ``t`` first), with each
column's unit; the run's events, config, info, metrics and end state
where each format keeps such things:

========  ==========================================  ============================================
format    the table and its units                     events, config, info, metrics, run
========  ==========================================  ============================================
parquet   one column per field; field metadata        the file's key-value metadata, JSON
          ``unit``                                     (``eadc.events``, ``eadc.config``, ...)
csv       a header of the field names                 a sidecar ``<out>.json`` (``columns`` with
                                                      their units, ``events``, ``config``, ...)
mat       a column vector a field (``t``, ``d``...),     structs ``events`` (t, kind, message,
          their order in cell ``fields``, ``units``   severity, values_json), ``config``,
                                                      ``info``, ``metrics``, ``run``; and
                                                      ``config_json`` (the exact JSON)
h5        compound dataset ``/steps``, chunked;       attributes of the file's root, JSON
          its attribute ``units`` (JSON)              (``events``, ``config``, ...)
========  ==========================================  ============================================

The file is read chunk by chunk (``load(path, steps=...)``) and written as
it is read: Parquet, CSV and HDF5 take one chunk's memory, whatever the
length of the run.  ``scipy.io.savemat`` writes a whole variable at once,
so the MATLAB export first gathers each column in a temporary file beside
the output and appends the columns to the .mat one variable at a time
(one column's memory, not the run's).  The writers are the formats' own
libraries (pyarrow, the csv module, scipy.io, h5py); nothing here writes a
file format by hand.
"""
from __future__ import annotations

import builtins
import csv
import io
import json
import math
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import IO, Any, Iterable

import numpy as np

from engine.telemetry import WIDE_FIELDS as FIELDS

from .layout import (
    ACTUATOR_2,
    COMPENSATOR,
    DOFS,
    ESTIMATES,
    OPENSEES,
    SIGNALS,
    SUBSTRUCTURE,
    TIMING,
    TOPICS,
    UNITS,
    RecordingWarning,
)
from .reader import load, summary

builtins_open = builtins.open

FORMATS = ("parquet", "csv", "mat", "h5")
SUFFIXES = {"parquet": ".parquet", "csv": ".csv", "mat": ".mat", "h5": ".h5"}
MEDIA_TYPES = {"parquet": "application/vnd.apache.parquet", "csv": "text/csv",
               "mat": "application/x-matlab-data", "h5": "application/x-hdf5"}
_TOPIC_FIELDS = {ch.topic: ch.fields for ch in (SIGNALS, ESTIMATES, SUBSTRUCTURE, TIMING, COMPENSATOR,
                                                         OPENSEES, ACTUATOR_2, DOFS)}


class ExportError(ValueError):
    """An export that cannot be made as asked; the message says what to change."""


def pick_fields(available: Iterable[str], channels: list[str] | None) -> list[str]:
    """The fields to export, in ``engine.telemetry.FIELDS`` order, ``t``
    first: every one the recording has, or those ``channels`` names (field
    names or topics such as ``/eadc/estimates``)."""
    available = [f for f in FIELDS if f in set(available)]
    if not channels:
        return available
    wanted = {"t"}
    for name in channels:
        if name in _TOPIC_FIELDS:
            wanted.update(f for f in _TOPIC_FIELDS[name] if f in available)
        elif name in available:
            wanted.add(name)
        else:
            raise ExportError(f"--channels {name!r}: not a field or topic of this recording; it has the "
                              f"fields {', '.join(available)} (topics {', '.join(t for t in TOPICS if t in _TOPIC_FIELDS)})")
    return [f for f in available if f in wanted]


def kept(first: int, t: np.ndarray, every: int, t_from: float | None, t_to: float | None) -> np.ndarray:
    """Which steps of a run of them (its first the run's step ``first``)
    are kept: steps 0, every, 2 every... of the run, with t_from <= t <= t_to."""
    keep = np.zeros(len(t), bool)
    keep[(-first) % every::every] = True
    if t_from is not None:
        keep &= t >= t_from
    if t_to is not None:
        keep &= t <= t_to
    return keep


def check(fmt: str, every: int, t_from: float | None, t_to: float | None) -> None:
    if fmt not in FORMATS:
        raise ExportError(f"format {fmt!r} is not one eadc-lab exports: allowed {', '.join(FORMATS)}")
    if not isinstance(every, int) or every < 1:
        raise ExportError(f"every={every!r}: a whole number of 1 or more (every N-th step is kept)")
    for name, v in (("from", t_from), ("to", t_to)):
        if v is not None and not math.isfinite(v):
            raise ExportError(f"{name}={v!r}: a time in s from the run's start")
    if t_from is not None and t_to is not None and t_to < t_from:
        raise ExportError(f"to={t_to:g} s is before from={t_from:g} s: give from <= to")


def export(path, out, fmt: str, channels: list[str] | None = None, every: int = 1,
           t_from: float | None = None, t_to: float | None = None) -> Path:
    """Write the recording ``path`` to ``out`` in ``fmt`` (``FORMATS``):
    every ``every``-th step with ``t_from <= t <= t_to`` (s), the fields of
    ``channels`` (default all).  A CSV's sidecar goes to ``<out>.json``.
    Returns ``out``.  Raises ``ExportError`` for a request it cannot take,
    ``RecordingError`` for a file that is not a recording."""
    check(fmt, every, t_from, t_to)
    out = Path(out)
    if fmt in ("mat", "h5"):
        tmp = out.with_name(f".{out.name}.exporting-{os.getpid()}")
        try:
            _write_file(path, tmp, fmt, channels, every, t_from, t_to)
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
        return out
    with open(out, "wb") as f:
        meta = write_stream(path, f, fmt, channels, every, t_from, t_to)
    if fmt == "csv":
        Path(f"{out}.json").write_text(json.dumps(meta, indent=1, allow_nan=False, default=str), encoding="utf-8")
    return out


def write_stream(path, f: IO[bytes], fmt: str, channels=None, every: int = 1, t_from=None, t_to=None) -> dict:
    """Parquet or CSV written to ``f`` as the chunks are decoded (``f``
    needs only ``write``: a pipe, a socket, an HTTP answer).  Returns the
    metadata (a CSV's sidecar)."""
    check(fmt, every, t_from, t_to)
    if fmt == "parquet":
        sink = _ParquetSink(f)
    elif fmt == "csv":
        sink = _CsvSink(f)
    else:
        raise ExportError(f"format {fmt} is written to a file, not a stream (it needs to seek)")
    return _run(path, sink, channels, every, t_from, t_to)


def sidecar(path, channels=None) -> dict:
    """The CSV export's sidecar (columns and units, events, config, info,
    metrics, run) without the table: the steps are decoded for the events."""
    return _run(path, _NullSink(), channels, 1, None, None)


def _write_file(path, out: Path, fmt: str, channels, every, t_from, t_to) -> dict:
    if fmt == "h5":
        return _run(path, _H5Sink(out), channels, every, t_from, t_to)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        n = summary(path)["n_steps"]
    return _run(path, _MatSink(out, n // every + 1), channels, every, t_from, t_to)


# --------------------------------------------------------------------------
# the pass over the file

def _run(path, sink, channels, every, t_from, t_to) -> dict:
    state = {"fields": None}

    def steps(first: int, columns: dict) -> None:
        if state["fields"] is None:
            state["fields"] = pick_fields(columns, channels)
            sink.begin(state["fields"], {f: UNITS.get(f, "") for f in state["fields"]})
        keep = kept(first, columns["t"], every, t_from, t_to)
        if keep.any():
            sink.rows({f: np.ascontiguousarray(columns[f][keep]) for f in state["fields"]})

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)       # a cut file: its whole chunks
        rec = load(path, steps=steps)
    if state["fields"] is None:                 # no step at all: the table has its columns, no row
        state["fields"] = ["t"]
        sink.begin(state["fields"], {f: UNITS.get(f, "") for f in state["fields"]})
    meta = {
        "columns": [{"name": f, "unit": UNITS.get(f, "")} for f in state["fields"]],
        "events": rec.events, "config": rec.config, "info": rec.info, "metrics": rec.metrics,
        "run": {"run_id": rec.run_id, "state": rec.state, "reason": rec.reason, "n_steps": rec.n_steps,
                "start_ns": rec.start_ns, "complete": rec.complete, "recovered_note": rec.recovered_note,
                "source": Path(path).name, "every": every, "from": t_from, "to": t_to},
    }
    sink.end(_jsonable(meta))
    return _jsonable(meta)


def _jsonable(x: Any) -> Any:
    """NaN and infinities as None: the metadata is strict JSON."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


def _dumps(x: Any) -> str:
    return json.dumps(x, allow_nan=False, separators=(",", ":"), default=str)


# --------------------------------------------------------------------------
# one sink per format: begin(fields, units), rows(columns), end(meta)

class _NullSink:
    def begin(self, fields, units):
        pass

    def rows(self, columns):
        pass

    def end(self, meta):
        pass


class _CsvSink:
    """Floats as Python writes them (``repr``): read back, every value is
    the float64 recorded, NaN included ("nan")."""

    def __init__(self, f):
        self.text = io.TextIOWrapper(f, encoding="utf-8", newline="", write_through=True)
        self.writer = csv.writer(self.text)

    def begin(self, fields, units):
        self.fields = fields
        self.writer.writerow(fields)

    def rows(self, columns):
        block = np.column_stack([columns[f] for f in self.fields])
        self.writer.writerows(block.tolist())

    def end(self, meta):
        self.text.flush()
        self.text.detach()


class _ParquetSink:
    def __init__(self, f):
        self.f = f

    def begin(self, fields, units):
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.pa = pa
        self.schema = pa.schema([pa.field(f, pa.float64(), metadata={"unit": units[f]}) for f in fields])
        self.writer = pq.ParquetWriter(self.f, self.schema, compression="zstd")

    def rows(self, columns):
        self.writer.write_table(self.pa.table({f: columns[f] for f in self.schema.names}, schema=self.schema))

    def end(self, meta):
        self.writer.add_key_value_metadata({f"eadc.{k}": _dumps(v) for k, v in meta.items()})
        self.writer.close()


class _H5Sink:
    def __init__(self, out: Path):
        import h5py

        self.file = h5py.File(out, "w")

    def begin(self, fields, units):
        self.dtype = np.dtype([(f, "<f8") for f in fields])
        self.ds = self.file.create_dataset("steps", shape=(0,), maxshape=(None,), dtype=self.dtype,
                                           chunks=(8192,), compression="gzip", compression_opts=1)
        self.ds.attrs["units"] = _dumps(units)
        self.n = 0

    def rows(self, columns):
        m = len(next(iter(columns.values())))
        block = np.empty(m, self.dtype)
        for f in self.dtype.names:
            block[f] = columns[f]
        self.ds.resize((self.n + m,))
        self.ds[self.n:] = block
        self.n += m

    def end(self, meta):
        for k, v in meta.items():
            self.file.attrs[k] = _dumps(v)
        self.file.close()


class _MatSink:
    """Each column gathered in a temporary file of its own (plain writes,
    chunk by chunk), then written as a variable of its own through scipy's
    MAT 5 writer, one column in memory at a time: savemat takes whole
    arrays, and a struct of all the columns would hold the whole table."""

    def __init__(self, out: Path, most: int):
        self.out = out

    def begin(self, fields, units):
        self.fields, self.units = fields, units
        self.tmp = tempfile.mkdtemp(dir=self.out.parent, prefix=f".{self.out.name}.columns-")
        self.files = [builtins_open(os.path.join(self.tmp, f"{i}.f8"), "wb") for i in range(len(fields))]

    def rows(self, columns):
        for f, name in zip(self.files, self.fields):
            f.write(np.ascontiguousarray(columns[name], "<f8").tobytes())

    def end(self, meta):
        from scipy.io.matlab import savemat

        try:
            for f in self.files:
                f.close()
            ev = meta["events"]
            events = {"t": np.array([e.get("t") for e in ev], float).reshape(-1, 1),
                      "kind": _cells([e.get("kind", "") for e in ev]),
                      "message": _cells([e.get("message", "") for e in ev]),
                      "severity": _cells([e.get("severity") or "" for e in ev]),
                      "values_json": _cells([_dumps(e.get("values") or {}) for e in ev])}
            with builtins_open(self.out, "wb") as f:
                savemat(f, {"fields": _cells(list(self.fields)), "units": dict(self.units), "events": events,
                            "config": _matlab(meta["config"]), "config_json": _dumps(meta["config"]),
                            "info": _matlab(meta["info"]), "metrics": _matlab(meta["metrics"]),
                            "run": _matlab(meta["run"])},
                        format="5", long_field_names=True, do_compression=False, oned_as="column")
                for i, name in enumerate(self.fields):      # appended variable by variable: one column in memory
                    column = np.fromfile(os.path.join(self.tmp, f"{i}.f8"), "<f8").reshape(-1, 1)
                    savemat(f, {name: column}, format="5", do_compression=False, oned_as="column")
                    del column
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)


def _cells(items: list) -> np.ndarray:
    """A MATLAB cell array (column) of ``items``."""
    out = np.empty((len(items), 1), dtype=object)
    for i, v in enumerate(items):
        out[i, 0] = v
    return out


def _matlab(x: Any) -> Any:
    """A JSON value as savemat takes it: dicts as structs (keys a MATLAB
    field cannot be are made into one), None as [], lists of numbers as
    vectors, other lists as cells."""
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            name = "".join(c if c.isalnum() or c == "_" else "_" for c in str(k))
            if not name or not name[0].isalpha():
                name = "x" + name
            out[name] = _matlab(v)
        return out
    if x is None:
        return np.empty((0, 0))
    if isinstance(x, bool):
        return x
    if isinstance(x, (list, tuple)):
        if x and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x):
            return np.asarray(x, float)
        return _cells([_matlab(v) for v in x])
    return x

