"""Cost of reading a ground-motion file at the size cap: engine.signals'
readers (.AT2 and two-column text) against numpy.loadtxt on the same text,
time (median of a few repeats) and peak Python memory (tracemalloc),
measured in the same process.  A benchmark, not a test.

    python bench/bench_signal_files.py [--lines 830000] [--repeats 3]

The default is a two-column record just under engine.files.MAX_FILE_BYTES
(16 MiB; 640,000 lines of "t, a"), and an .AT2 file of the same values,
five a line: the worst a user can make a run read.  numpy.loadtxt is the
reference (a C parser that says less about a bad line).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.files import MAX_FILE_BYTES  # noqa: E402
from engine.signals import read_at2, read_text  # noqa: E402


def write_files(folder: Path, n: int) -> tuple[Path, Path]:
    acc = 0.3 * np.sin(np.arange(n) * 0.01) * np.exp(-np.arange(n) / n)
    text = folder / "record.csv"
    text.write_text("".join(f"{0.005 * i:.3f}, {a:.8E}\n" for i, a in enumerate(acc)))
    at2 = folder / "record.AT2"
    values = [f"{a:.7E}" for a in acc]
    body = "\n".join("  ".join(values[i:i + 5]) for i in range(0, n, 5))
    at2.write_text(f"PEER BENCH\nRECORD\nACCELERATION TIME HISTORY IN UNITS OF G\nNPTS= {n}, DT= .00500 SEC\n{body}\n")
    return text, at2


def measure(fn, repeats: int) -> tuple[float, float]:
    """Median seconds, and peak traced MiB of one more call."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return statistics.median(times), peak / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=640_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        text, at2 = write_files(Path(tmp), args.lines)
        print(f"{args.lines} samples; {text.stat().st_size / 2**20:.1f} MiB text, {at2.stat().st_size / 2**20:.1f} MiB "
              f".AT2 (cap {MAX_FILE_BYTES / 2**20:g} MiB)")
        ref_s, ref_mib = measure(lambda: np.loadtxt(text, delimiter=","), args.repeats)
        rows = [("numpy.loadtxt (reference)", ref_s, ref_mib),
                ("engine.signals.read_text", *measure(lambda: read_text(text), args.repeats)),
                ("engine.signals.read_at2", *measure(lambda: read_at2(at2), args.repeats))]
    print(f"  {'reader':<28} {'time':>8} {'x ref':>6} {'peak':>10} {'x ref':>6}")
    for name, s, mib in rows:
        print(f"  {name:<28} {s:7.2f}s {s / ref_s:6.1f} {mib:7.0f} MiB {mib / ref_mib:6.1f}")


if __name__ == "__main__":
    main()
