"""Cost of the compare view's endpoint, GET /api/recordings/{id}/signals:
``server.envelope.envelope`` (per-bucket min and max of every signal)
against reading the file with ``engine.recording.load``, which it needs
first, measured in the same process on the same case1 recording (medians of
a few repeats); and the size of the JSON answer.  A benchmark, not a test.

    python bench/bench_signals.py [--preset case1] [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.presets import build_config  # noqa: E402
from engine.recording import load  # noqa: E402
from engine.run import Run  # noqa: E402
from server.envelope import envelope  # noqa: E402


def median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="case1")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run = Run(build_config(args.preset), out_dir=tmp)
        assert run.execute()["state"] == "completed"
        rec = load(run.path)
        size = run.path.stat().st_size
        t_load = median_s(lambda: load(run.path), args.repeats)
        print(f"{args.preset}: {rec.n_steps} steps, {size / 1e6:.1f} MB file")
        print(f"{'what':<28} {'time, ms':>9} {'x load':>7} {'answer, kB':>11}")
        print(f"{'load (the reference)':<28} {t_load * 1e3:9.1f} {1.0:7.2f} {'':>11}")
        for points in (1200, 2000, 20000):
            t_env = median_s(lambda: envelope(rec, points), args.repeats)
            body = json.dumps({"id": run.id, **envelope(rec, points)}).encode()
            print(f"{f'envelope, points={points}':<28} {t_env * 1e3:9.1f} {t_env / t_load:7.2f} "
                  f"{len(body) / 1e3:11.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
