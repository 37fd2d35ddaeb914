"""Memory and time of a campaign's results file as it grows: the streaming
store (``engine.campaign.store.ResultsStore``: the rows since the last flush
held, the old file copied across in batches) against the whole-table
rewrite it replaced (every row held, the whole table built at each flush),
measured in the same run on the same rows.  A benchmark, not a test.

    python bench/bench_campaign_store.py [--samples 5000] [--flush 100]

Each row is as a campaign writes it: a grid key, the metrics, the
resolved config as JSON (about 3 kB: the bulk of a row).  Printed: peak
Python memory (tracemalloc, so the Python objects held: Arrow's own buffers
are not counted, which for the streamed store are one batch of at most
2048 rows) while adding and flushing, the file's size and the wall time,
for both.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.campaign.store import ResultsStore, _cell  # noqa: E402
from engine.metrics import METRIC_NAMES  # noqa: E402
from engine.presets import build_config  # noqa: E402


def rows(n: int):
    config = json.dumps(build_config("case1").model_dump(mode="json"), sort_keys=True)
    for i in range(n):
        yield {"key": f"{i:024x}", "seed": i, "state": "completed", "compensator.alpha": float(i % 50),
               **{m: 0.001 * i for m in METRIC_NAMES}, "sample_wall_s": 0.5, "worker": "host:1",
               "version": "0", "config": config.replace("case1", f"case1-{i}")}


def streamed(path: Path, n: int, every: int) -> None:
    store = ResultsStore(path, {"compensator.alpha": pa.float64()}, {"spec": "bench"})
    for i, row in enumerate(rows(n), 1):
        store.add(row)
        if i % every == 0:
            store.flush()
    store.flush()


def held(path: Path, n: int, every: int) -> None:
    """The store before: every row in a list, the whole table made and written at each flush."""
    schema = ResultsStore(path.with_suffix(".schema"), {"compensator.alpha": pa.float64()}, {"spec": "bench"}).schema
    kept = []
    for i, row in enumerate(rows(n), 1):
        kept.append(row)
        if i % every == 0 or i == n:
            cols = {f.name: [_cell(r.get(f.name), f.type) for r in kept] for f in schema}
            pq.write_table(pa.table(cols, schema=schema), path)


def measure(fn, path: Path, n: int, every: int) -> dict:
    tracemalloc.start()
    t0 = time.perf_counter()
    fn(path, n, every)
    wall = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert pq.ParquetFile(path).metadata.num_rows == n
    return {"peak_mb": peak / 2**20, "wall_s": wall, "file_mb": path.stat().st_size / 2**20}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--flush", type=int, default=100, help="rows between flushes")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = {name: measure(fn, Path(tmp) / f"{name}.parquet", args.samples, args.flush)
               for name, fn in (("held (before)", held), ("streamed", streamed))}
    print(f"\n{args.samples:,} rows, a flush every {args.flush}\n")
    print(f"{'store':<16} {'peak MB':>9} {'wall s':>8} {'file MB':>8}")
    for name, m in out.items():
        print(f"{name:<16} {m['peak_mb']:9.1f} {m['wall_s']:8.1f} {m['file_mb']:8.1f}")
    a, b = out["held (before)"], out["streamed"]
    print(f"\nstreamed / held: peak memory x{b['peak_mb'] / a['peak_mb']:.3f}, wall x{b['wall_s'] / a['wall_s']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
