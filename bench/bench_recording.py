"""Cost of recording a run, in us per step: engine.recording.RecordingWriter
against the stock mcap.writer.Writer on the same data, measured in the same
process (medians of a few repeats).  A benchmark, not a test.

    python bench/bench_recording.py [--steps 100000] [--repeats 3] [--block 2000]

Both write the same four per-step channels (signals, estimates,
substructure, timing) with the same protobuf bytes and zstd chunks; the
stock writer gets its message bytes from one numpy fill, so what is timed
is the writer itself.  Then the reading of one such file: the summary
from its summary section (``verify=False``), the verified summary the
recordings list is built from (every chunk decompressed and checked, to
find damage) and a whole ``load``.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine import recording  # noqa: E402
from engine.telemetry import COL, N_FIELDS  # noqa: E402


def synthetic_rows(n: int, dt: float = 1e-4, seed: int = 1) -> np.ndarray:
    """A plausible run: 2 Hz sine tracking with sensor noise and converging
    estimates (low mantissa bits are noise, as on a real rig)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    rows = np.zeros((n, N_FIELDS))
    rows[:, COL["t"]] = t
    d = 0.05 * np.sin(2 * np.pi * 2 * t)
    rows[:, COL["d"]] = d
    rows[:, COL["r"]] = d * 1.03 + 1e-4 * rng.standard_normal(n)
    rows[:, COL["y"]] = 0.97 * np.sin(2 * np.pi * 2 * (t - 0.025)) * 0.05 \
        + 1e-5 * rng.standard_normal(n)
    rows[:, COL["F"]] = 8e5 * rows[:, COL["y"]]
    conv = 1 - np.exp(-t / 0.5)
    rows[:, COL["tau_hat"]] = 0.01 + 0.015 * conv + 1e-5 * rng.standard_normal(n)
    rows[:, COL["k_hat"]] = 0.1 + 0.87 * conv + 1e-4 * rng.standard_normal(n)
    for name in ("P_y", "P_tau", "P_k"):
        rows[:, COL[name]] = 1e-6 * np.exp(-t) + 1e-9 * rng.random(n)
    rows[:, COL["innovation"]] = 1e-5 * rng.standard_normal(n)
    rows[:, COL["tau_true"]] = 0.025
    rows[:, COL["k_true"]] = 0.97
    rows[:, COL["a_abs"]] = rng.standard_normal(n)
    rows[:, COL["x_top"]] = 0.01 * np.sin(2 * np.pi * t)
    rows[:, COL["lateness"]] = 2e-6 * rng.random(n)
    rows[:, COL["rtt"]] = 3e-4 + 1e-5 * rng.random(n)
    return rows


def write_ours(path: Path, rows: np.ndarray, block: int) -> None:
    with recording.RecordingWriter(path, run_id="bench", config={}, info={},
                                   substructure=True, timing=True) as w:
        for i in range(0, len(rows), block):
            w.write_block(rows[i:i + block])


def write_stock(path: Path, rows: np.ndarray, block: int) -> None:
    from mcap.writer import CompressionType, Writer

    layout = recording.layout.StepLayout(recording.layout.step_channels(True, True))
    start_ns = time.time_ns()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        ids = []
        for ch in layout.channels:
            sid = w.register_schema(ch.schema_name, "protobuf", recording.layout.file_descriptor_set(
                "eadc", ch.message, ch.fields))
            ids.append(w.register_channel(ch.topic, "protobuf", sid))
        for i in range(0, len(rows), block):
            part = rows[i:i + block]
            log_time = start_ns + np.rint(part[:, COL["t"]] * 1e9).astype(np.int64)
            # the same protobuf bytes as ours, cut out of one numpy fill
            steps = np.frombuffer(layout.encode(part, i, log_time), np.uint8).reshape(
                len(part), layout.size)
            for k in range(len(part)):
                lt = int(log_time[k])
                for cid, ch, o in zip(ids, layout.channels, layout.offsets):
                    data = steps[k, o + 31:o + ch.record_size].tobytes()
                    w.add_message(cid, log_time=lt, data=data, publish_time=lt, sequence=i + k)
        w.finish()


def time_it(fn, rows: np.ndarray, block: int, repeats: int) -> tuple[float, int]:
    samples, size = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            path = Path(tmp) / f"run{r}.mcap"
            t0 = time.perf_counter()
            fn(path, rows, block)
            samples.append(time.perf_counter() - t0)
            size = os.path.getsize(path)
    return statistics.median(samples) / len(rows) * 1e6, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block", type=int, default=2000, help="rows per write_block")
    args = ap.parse_args()
    rows = synthetic_rows(args.steps)
    print(f"{args.steps} steps, 4 per-step channels, blocks of {args.block} rows, "
          f"median of {args.repeats}")
    for name, fn in (("eadc RecordingWriter", write_ours), ("stock mcap Writer", write_stock)):
        us, size = time_it(fn, rows, args.block, args.repeats)
        print(f"  {name:22s} {us:8.2f} us/step   {size / 1e6:6.1f} MB")
    # what the recordings list pays per new file to find damage (summary verifies every
    # chunk), beside the summary section alone and a whole load, on the same file
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        write_ours(path, rows, args.block)
        print(f"reading that file ({os.path.getsize(path) / 1e6:.1f} MB), median of {args.repeats}:")
        for name, fn in (("summary, verify=False", lambda: recording.summary(path, verify=False)),
                         ("summary (verified)", lambda: recording.summary(path)), ("load", lambda: recording.load(path))):
            samples = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                fn()
                samples.append(time.perf_counter() - t0)
            print(f"  {name:22s} {statistics.median(samples) * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
