"""Cost of the compare view's endpoint, GET /api/recordings/{id}/signals:
``server.envelope.envelope`` (per-bucket min and max of every signal, the
file read chunk by chunk), and of what a report figure reads
(``engine.report.load_for_figures``: every m-th step, chunk by chunk),
against reading the whole file with ``engine.recording.load``, measured in the same process on the same case1
recording (medians of a few repeats): time, peak memory (tracemalloc) and
the size of the JSON answer.  A benchmark, not a test.

    python bench/bench_signals.py [--preset case1] [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.presets import build_config  # noqa: E402
from engine.report import load_for_figures  # noqa: E402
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


def peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="case1")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run = Run(build_config(args.preset), out_dir=tmp)
        assert run.execute()["state"] == "completed"
        n_steps = load(run.path).n_steps
        size = run.path.stat().st_size
        t_load = median_s(lambda: load(run.path), args.repeats)
        m_load = peak_mb(lambda: load(run.path))
        print(f"{args.preset}: {n_steps} steps, {size / 1e6:.1f} MB file")
        print(f"{'what':<28} {'time, ms':>9} {'x load':>7} {'peak MB':>8} {'x load':>7} {'answer, kB':>11}")
        print(f"{'load (the reference)':<28} {t_load * 1e3:9.1f} {1.0:7.2f} {m_load:8.1f} {1.0:7.2f} {'':>11}")
        for points in (1200, 2000, 20000):
            t_env = median_s(lambda: envelope(run.path, points), args.repeats)
            m_env = peak_mb(lambda: envelope(run.path, points))
            body = json.dumps({"id": run.id, **envelope(run.path, points)}).encode()
            print(f"{f'envelope, points={points}':<28} {t_env * 1e3:9.1f} {t_env / t_load:7.2f} "
                  f"{m_env:8.1f} {m_env / m_load:7.2f} {len(body) / 1e3:11.0f}")
        t_fig = median_s(lambda: load_for_figures(run.path), args.repeats)
        m_fig = peak_mb(lambda: load_for_figures(run.path))
        print(f"{'load_for_figures (a figure)':<28} {t_fig * 1e3:9.1f} {t_fig / t_load:7.2f} "
              f"{m_fig:8.1f} {m_fig / m_load:7.2f} {'':>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
