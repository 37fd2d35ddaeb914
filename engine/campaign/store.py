"""The results of a campaign: one Parquet file, one row per sample.

Columns, in order: each grid or random key under its dotted name, then
``key`` (the sample's hash), ``seed``, ``state``, ``reason``, every metric of
``engine.metrics.METRIC_NAMES``, ``sample_wall_s`` (the whole sample on its
worker: build, run, metrics), ``worker``, ``version``, ``recording`` (with
``keep_files``) and ``config`` (the resolved run config, JSON).  Every column
is nullable and the metric columns are always there, so the schema does not
depend on which metrics a run produced.

The file is rewritten whole and atomically: a temporary file in the same
folder, fsync, rename over the old one, fsync of the folder.  A kill leaves
the previous complete file, never a half-written one.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..metrics import COUNT_METRICS, METRIC_NAMES

FIXED = (("key", pa.string()), ("seed", pa.int64()), ("state", pa.string()), ("reason", pa.string()))
TAIL = (("sample_wall_s", pa.float64()), ("worker", pa.string()), ("version", pa.string()),
        ("recording", pa.string()), ("config", pa.string()))
METADATA_KEY = b"eadc.campaign"


class ResultsError(ValueError):
    """The results file in a campaign folder cannot be read or extended."""


def metric_fields() -> list[pa.Field]:
    return [pa.field(name, pa.int64() if name in COUNT_METRICS else pa.float64()) for name in METRIC_NAMES]


def param_type(values: list) -> pa.DataType:
    """The Arrow type of a grid / random key's column, from its values."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.float64()
    if all(isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) for v in present):
        return pa.list_(pa.float64())
    return pa.string()


def _wider(a: pa.DataType, b: pa.DataType) -> pa.DataType:
    """One type for a key whose column type changed between two specs."""
    if a == b:
        return a
    numeric = (pa.types.is_integer, pa.types.is_floating)
    if any(t(a) for t in numeric) and any(t(b) for t in numeric):
        return pa.float64()
    return pa.string()


def _cell(value, kind: pa.DataType):
    if value is None:
        return None
    if pa.types.is_string(kind) and not isinstance(value, str):
        return json.dumps(value)
    if pa.types.is_floating(kind):
        return float(value)
    if pa.types.is_integer(kind):
        return int(value)
    return value


class ResultsStore:
    """The rows of one results file: those already there and those added.

    Parameters
    ----------
    path : Path
        The Parquet file (need not exist).
    param_types : dict
        Arrow type of each grid / random key of the current spec; keys of
        rows from an earlier spec are kept as columns too.
    metadata : dict
        Stored in the file's schema metadata (spec, keys, version).
    """

    def __init__(self, path: Path, param_types: dict[str, pa.DataType], metadata: dict):
        self.path = Path(path)
        self.rows: list[dict] = []
        self.param_types = dict(param_types)
        old_meta = {}
        if self.path.exists():
            try:
                table = pq.read_table(self.path)
            except (pa.ArrowException, OSError) as exc:
                raise ResultsError(f"{self.path} is not a readable Parquet file ({exc}): move it away or "
                                   "choose another --out; nothing was run or overwritten") from None
            fixed = {name for name, _ in FIXED + TAIL} | set(METRIC_NAMES)
            for f in table.schema:
                if f.name not in fixed:
                    self.param_types[f.name] = _wider(f.type, self.param_types.get(f.name, f.type))
            if "key" not in table.column_names:
                raise ResultsError(f"{self.path} is not an eadc campaign results file (no key column): "
                                   "move it away or choose another --out")
            self.rows = table.to_pylist()
            raw = (table.schema.metadata or {}).get(METADATA_KEY)
            old_meta = json.loads(raw) if raw else {}
        self.metadata = {**old_meta, **metadata}
        self.schema = self._schema()

    def _schema(self) -> pa.Schema:
        fields = [pa.field(k, t) for k, t in self.param_types.items()]
        fields += [pa.field(n, t) for n, t in FIXED] + metric_fields() + [pa.field(n, t) for n, t in TAIL]
        return pa.schema(fields, metadata={METADATA_KEY: json.dumps(self.metadata).encode()})

    def done(self) -> set[str]:
        """Keys of the samples that have a row."""
        return {row["key"] for row in self.rows}

    def add(self, row: dict) -> None:
        self.rows.append(row)

    def flush(self) -> None:
        """Rewrite the file with every row: temporary file, fsync, rename."""
        cols = {f.name: [_cell(row.get(f.name), f.type) for row in self.rows] for f in self.schema}
        table = pa.table(cols, schema=self.schema)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                pq.write_table(table, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)
        fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_results(path: Path) -> tuple[list[dict], dict]:
    """Rows and metadata of a results file."""
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ResultsError(f"{path} not found: run `eadc campaign SPEC.toml --out {Path(path).parent}` first") from None
    except (pa.ArrowException, OSError) as exc:
        raise ResultsError(f"{path} is not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    return table.to_pylist(), (json.loads(raw) if raw else {})
