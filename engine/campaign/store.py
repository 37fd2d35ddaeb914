"""The results of a campaign: one Parquet file, one row per sample.

Columns, in order: each grid or random key under its dotted name, then
``key`` (the sample's hash), ``seed``, ``state``, ``reason``, every metric of
``engine.metrics.METRIC_NAMES``, ``sample_wall_s`` (the whole sample on its
worker: build, run, metrics), ``worker``, ``version``, ``recording`` (with
``keep_files``) and ``config`` (the resolved run config, JSON).  Every column
is nullable and the metric columns are always there, so the schema does not
depend on which metrics a run produced.

The file is rewritten atomically: a temporary file in the same folder,
fsync, rename over the old one, fsync of the folder.  A kill leaves the
previous complete file, never a half-written one.  Rows are streamed, not
held: a flush copies the old file across batch by batch and appends the rows
added since, so the store keeps only those and each sample's key and state,
whatever the size of the campaign.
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
    """The results file of a campaign: the rows already there (on disk, by
    key and state only) and those added since the last ``flush``.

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

    BATCH_ROWS = 2048   # rows of the old file copied at a time by a flush

    def __init__(self, path: Path, param_types: dict[str, pa.DataType], metadata: dict):
        self.path = Path(path)
        self.pending: list[dict] = []
        self.states: dict[str, str | None] = {}     # key -> state of every row, in the file or pending
        self.param_types = dict(param_types)
        old_meta = {}
        if self.path.exists():
            try:
                old = pq.ParquetFile(self.path)
                schema = old.schema_arrow
                names = set(schema.names)
                if "key" not in names:
                    raise ResultsError(f"{self.path} is not an eadc campaign results file (no key column): "
                                       "move it away or choose another --out")
                table = old.read(columns=["key", "state"] if "state" in names else ["key"])
            except (pa.ArrowException, OSError) as exc:
                raise ResultsError(f"{self.path} is not a readable Parquet file ({exc}): move it away or "
                                   "choose another --out; nothing was run or overwritten") from None
            fixed = {name for name, _ in FIXED + TAIL} | set(METRIC_NAMES)
            for f in schema:
                if f.name not in fixed:
                    self.param_types[f.name] = _wider(f.type, self.param_types.get(f.name, f.type))
            states = table.column("state").to_pylist() if "state" in names else [None] * table.num_rows
            self.states = dict(zip(table.column("key").to_pylist(), states))
            raw = (schema.metadata or {}).get(METADATA_KEY)
            old_meta = json.loads(raw) if raw else {}
        self.metadata = {**old_meta, **metadata}
        self.schema = self._schema()

    def _schema(self) -> pa.Schema:
        fields = [pa.field(k, t) for k, t in self.param_types.items()]
        fields += [pa.field(n, t) for n, t in FIXED] + metric_fields() + [pa.field(n, t) for n, t in TAIL]
        return pa.schema(fields, metadata={METADATA_KEY: json.dumps(self.metadata).encode()})

    def done(self) -> set[str]:
        """Keys of the samples that have a row."""
        return set(self.states)

    def failed(self, keys) -> int:
        """How many of ``keys`` have a row that did not complete."""
        return sum(1 for k in keys if k in self.states and self.states[k] != "completed")

    def add(self, row: dict) -> None:
        self.pending.append(row)
        self.states[row["key"]] = row.get("state")

    def flush(self) -> None:
        """Write the file anew: the old file's rows, batch by batch, then the
        rows added since; temporary file, fsync, rename."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                with pq.ParquetWriter(f, self.schema) as writer:
                    if self.path.exists():
                        for batch in pq.ParquetFile(self.path).iter_batches(batch_size=self.BATCH_ROWS):
                            writer.write_table(self._conform(pa.Table.from_batches([batch])))
                    if self.pending or not self.path.exists():
                        cols = {fl.name: [_cell(row.get(fl.name), fl.type) for row in self.pending]
                                for fl in self.schema}
                        writer.write_table(pa.table(cols, schema=self.schema))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)
        self.pending.clear()
        fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _conform(self, table: pa.Table) -> pa.Table:
        """Rows of the old file in the current schema: a column the old spec
        did not have is null, one whose type was widened is cast."""
        cols = []
        for fl in self.schema:
            if fl.name not in table.column_names:
                cols.append(pa.nulls(table.num_rows, fl.type))
                continue
            col = table.column(fl.name)
            if col.type != fl.type:
                try:
                    col = col.cast(fl.type)
                except (pa.ArrowException, ValueError):   # e.g. a list into a string column: as _cell writes it
                    col = pa.array([_cell(v, fl.type) for v in col.to_pylist()], fl.type)
            cols.append(col)
        return pa.Table.from_arrays(cols, schema=self.schema)


def read_states(path: Path) -> tuple[list[str | None], dict]:
    """The state column and the metadata of a results file (reads nothing else)."""
    try:
        f = pq.ParquetFile(path)
        names = f.schema_arrow.names
        states = f.read(columns=["state"]).column("state").to_pylist() if "state" in names else [None] * f.metadata.num_rows
    except FileNotFoundError:
        raise ResultsError(f"{path} not found") from None
    except (pa.ArrowException, OSError) as exc:
        raise ResultsError(f"{path} is not a readable Parquet file ({exc})") from None
    raw = (f.schema_arrow.metadata or {}).get(METADATA_KEY)
    return states, (json.loads(raw) if raw else {})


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
