"""The maRTHS trial with its plant in another process, over OpenFresco's
generic TCP protocol with two actuators, against the same trial in process.

    python bench/bench_marths_network.py [--seconds 10] [--repeats 5] [--compensator coupled]

The plant is served by ``eadc rig-emulator --marths`` (its own process, on
loopback, blocking receive); the client is ``engine.marths.remote``.  The
record is the engine's synthetic accelerogram at 0.12 g, so nothing outside
the project is needed.  In process and over the network alternate, each
``--repeats`` times; the table gives the medians of the time per simulated
second, their ratio, and the round trip of a getDaqResponse (its median and
99th percentile over every step of every networked repeat).  Each networked
trial's strokes are compared with the in-process trial's: they must be the
same floats.  A shared VM: read the ratio, not the seconds.
"""
from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.marths import plant, trial
from engine.marths.remote import RemotePlant
from engine.signals.synthetic import synthetic_accelerogram


class Timed(RemotePlant):
    """RemotePlant that keeps each step's round trip."""

    def __init__(self, rig):
        super().__init__(rig)
        self.rtts: list[float] = []

    def step(self, u):
        out = super().step(u)
        self.rtts.append(self.rig.last_rtt)
        return out


def start_emulator() -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-m", "engine.cli", "rig-emulator", "--port", "0", "--marths"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    line = proc.stdout.readline()
    m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    if not m:
        proc.kill()
        raise SystemExit(f"the emulator did not start: {line!r}")
    return proc, int(m.group(1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per trial (default 10)")
    ap.add_argument("--repeats", type=int, default=5, help="alternated pairs (default 5)")
    ap.add_argument("--compensator", default="coupled", choices=trial.COMPENSATORS[:3])
    args = ap.parse_args(argv)
    xg = synthetic_accelerogram(3, duration=args.seconds, dt=plant.DT, pga_g=0.12).acc
    trial.simulate(np.zeros(64), args.compensator, with_reference=False)   # kernels loaded outside the timing
    proc, port = start_emulator()
    local_s, remote_s, rtts, same = [], [], [], True
    try:
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            local = trial.simulate(xg, args.compensator, with_reference=False)
            local_s.append((time.perf_counter() - t0) / args.seconds)
            with Timed(RemotePlant.connect("127.0.0.1", port).rig) as rp:
                t0 = time.perf_counter()
                remote = trial.simulate(xg, args.compensator, rig=rp, with_reference=False)
                remote_s.append((time.perf_counter() - t0) / args.seconds)
                rtts.extend(rp.rtts)
            same &= bool(np.array_equal(local.trial.xa_m, remote.trial.xa_m))
    finally:
        proc.terminate()
        proc.wait(5)
    lo, re_ = statistics.median(local_s), statistics.median(remote_s)
    print(f"maRTHS trial, {args.compensator}, {args.seconds:g} s of the synthetic record at 0.12 g, "
          f"{xg.size} steps, {args.repeats} alternated pairs")
    print(f"{'plant':<34}{'s / simulated s':>16}{'x in process':>14}")
    print(f"{'in process':<34}{lo:>16.4f}{1.0:>14.2f}")
    print(f"{'emulator over loopback TCP':<34}{re_:>16.4f}{re_ / lo:>14.2f}")
    r = np.array(rtts) * 1e6
    print(f"getDaqResponse round trip: median {np.median(r):.0f} us, p99 {np.percentile(r, 99):.0f} us "
          f"({r.size} steps; dt = {plant.DT * 1e6:.0f} us)")
    print(f"strokes over the network identical to in process: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
