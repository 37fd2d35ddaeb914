"""Campaign throughput in samples/s on a Dask LocalCluster of 1 and 2 workers,
against the same samples run one after the other in this process (no Dask:
the reference, measured in the same run).  A benchmark, not a test.

    python bench/bench_campaign.py [--samples 200] [--preset case1] [--duration 2] [--workers 1 2]

Every sample is a headless fast run with no recording, as a campaign runs
it; each measurement starts from an empty campaign folder, so nothing is
reused.  Two rates per cluster: steady (samples between the first result
and the last, over that time: what a long campaign gets) and overall (all
samples over the whole call, the cluster's start, the workers' loading of
the compiled kernels and the shutdown included: what a short one gets).
Scaling efficiency = steady rate(N workers) / (N x steady rate(1 worker)).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.campaign import parse_spec, plan, run_campaign  # noqa: E402
from engine.campaign.worker import run_sample  # noqa: E402


def spec_for(samples: int, preset: str, duration: float):
    """``samples`` points of one grid key (alpha), one seed each."""
    alphas = [10.0 + 0.5 * i for i in range(samples)]
    return parse_spec({"preset": preset, "set": {"duration": duration}, "grid": {"compensator.alpha": alphas}})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--preset", default="case1")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per sample")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    spec = spec_for(args.samples, args.preset, args.duration)
    samples = plan(spec)
    run_sample(samples[0].config)  # compile the kernels once, outside every timing

    t0 = time.perf_counter()
    for s in samples:
        run_sample(s.config)
    serial = len(samples) / (time.perf_counter() - t0)

    rates = {}
    for n in args.workers:
        stamps = []
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            summary = run_campaign(spec, Path(d), workers=n,
                                   progress=lambda done, failed, total: done and stamps.append(time.perf_counter()))
            total = time.perf_counter() - t0
            assert summary["ran"] == len(samples) and summary["failed"] == 0, summary
        rates[n] = ((len(stamps) - 1) / (stamps[-1] - stamps[0]), len(samples) / total, stamps[0] - t0)

    print(f"{len(samples)} samples of {args.preset}, {args.duration:g} s simulated each\n")
    print(f"{'how':<34} {'steady/s':>9} {'vs serial':>10} {'efficiency':>11} {'overall/s':>10} {'1st result':>11}")
    print(f"{'serial, in this process (no Dask)':<34} {serial:9.2f} {1.0:10.2f} {'':>11} {serial:10.2f} {'':>11}")
    one = rates.get(1, (None,))[0]
    for n, (steady, overall, first) in rates.items():
        eff = f"{steady / (n * one):11.2f}" if one else f"{'':>11}"
        print(f"{f'LocalCluster, {n} worker(s)':<34} {steady:9.2f} {steady / serial:10.2f} {eff} {overall:10.2f} "
              f"{first:9.2f} s")


if __name__ == "__main__":
    main()
