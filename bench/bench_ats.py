"""Cost of a compensator step, ATS against EADC, measured in the same run.

    python bench/bench_ats.py [--repeats 5] [--steps 200000]

The compensator kernel alone, called from a compiled loop at dt = 0.1 ms
(the RTHS presets' period) on a 2 Hz sine d and a lagged y: ``none``,
``eadc`` and ``ats`` with windows of 0.1 s, 1 s and 10 s (1,000 to 100,000
samples).  The ATS's least squares is kept in running sums, so its cost
should not grow with the window; the table shows the cost per step, the
ratio to EADC and the memory of the compensator's state.

Medians of the repeats; this is a shared VM, so only same-run ratios mean much.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.compensator import compensate, make  # noqa: E402
from engine.config import CompensatorConfig  # noqa: E402

DT = 1e-4


@njit(cache=True, nogil=True)
def _drive(par, state, d, y):
    total = 0.0
    for k in range(d.size):
        r, _ = compensate(par, state, d[k], y[k], 0.025, 0.97)
        total += r
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200_000)
    args = ap.parse_args()
    t = np.arange(args.steps) * DT
    d = 0.05 * np.sin(2 * np.pi * 2.0 * t)
    y = 0.05 * np.sin(2 * np.pi * 2.0 * (t - 0.025)) + 1e-5 * np.random.default_rng(1).standard_normal(t.size)
    cases = [("none", CompensatorConfig(kind="none")), ("eadc", CompensatorConfig(kind="eadc"))]
    cases += [(f"ats, window {w:g} s", CompensatorConfig(kind="ats", window=w)) for w in (0.1, 1.0, 10.0)]
    _drive(*make(cases[-1][1], DT, 1.0), d[:100], y[:100])  # compile / load the cache
    rows = []
    for name, cfg in cases:
        times = []
        for _ in range(args.repeats):
            par, state = make(cfg, DT, 1.0)
            t0 = time.perf_counter()
            _drive(par, state, d, y)
            times.append((time.perf_counter() - t0) / args.steps)
        rows.append((name, statistics.median(times), state.nbytes))
    eadc = rows[1][1]
    print(f"compensator step at dt = {DT * 1e3:g} ms, {args.steps} steps, median of {args.repeats}")
    print(f"{'kind':<22} {'ns/step':>8} {'x eadc':>7} {'state':>10}")
    for name, cost, nbytes in rows:
        print(f"{name:<22} {cost * 1e9:8.1f} {cost / eadc:7.2f} {nbytes / 1024:8.1f} KiB")


if __name__ == "__main__":
    main()
