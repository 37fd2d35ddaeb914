"""The network rig on this machine: the loopback step round trip, and the
highest rate at which realtime mode holds its deadlines over it.  A
benchmark, not a test.

    python bench/bench_network.py [--seconds 3] [--rates 250,500,1000,2000,4000] [--exchanges 20000]

* round trip: ``OpenFrescoRig.read`` (getDaqResponse and its reply) then
  ``write`` (setTrialResponse) against ``eadc rig-emulator`` in its own
  process, in a bare loop, p50 / p99 / max of the read's round trip; then
  the same inside a fast-mode run (recording, draining and the compiled
  step around it);
* realtime: sim3 over the network rig at each rate (dt = 1 / rate, the
  emulator's dt the same), recorded, with no overrun abort; the fraction of
  steps that overran their period, next to ``engine.clock.bare_pacing`` (a
  paced loop doing no work) at the same dt, measured just before in the
  same process.  The answer is the highest rate that held, with every
  lower one.  A rate "holds" its deadlines when the network rig overran
  on under 0.1 % of its steps, or on no more than 0.5 percentage points
  above the bare pacing loop (on a shared machine the machine's own misses
  are not the network rig's).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.clock import bare_pacing  # noqa: E402
from engine.presets import build_config  # noqa: E402
from engine.rigs.openfresco import OpenFrescoRig  # noqa: E402
from engine.run import Run  # noqa: E402

HOLDS = 0.1    # %: a rate holds its deadlines when fewer of its steps than this overran,
EXCESS = 0.5   # or no more than this many percentage points above the bare pacing loop


class Emulator:
    def __init__(self, dt: float):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "engine.cli", "rig-emulator", "--port", "0", "--preset", "sim3",
             "--set", f"dt={dt}"], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if not m:
            raise RuntimeError(f"the emulator did not start: {line!r}")
        self.port = int(m.group(1))

    def stop(self):
        self.proc.terminate()
        self.proc.wait(5)


def percentiles_us(x: np.ndarray) -> tuple[float, float, float]:
    return float(np.percentile(x, 50) * 1e6), float(np.percentile(x, 99) * 1e6), float(np.max(x) * 1e6)


def bare_round_trip(port: int, n: int) -> np.ndarray:
    rig = OpenFrescoRig.connect("127.0.0.1", port)
    rtt = np.empty(n)
    try:
        for i in range(n):
            rig.read()
            rtt[i] = rig.last_rtt
            rig.write(0.0)
    finally:
        rig.close()
    return rtt


def bare_overrun_pct(dt: float, seconds: float) -> float:
    n = int(round(seconds / dt))
    lateness = np.zeros(n)
    bare_pacing(10, dt, time.monotonic() + 0.001, np.zeros(10))  # compiled before it is timed
    overruns = bare_pacing(n, dt, time.monotonic() + 0.001, lateness)
    return 100.0 * overruns / n


def run_network(port: int, dt: float, seconds: float, mode: str, out: Path) -> dict:
    cfg = build_config("sim3", sets=["rig.kind=openfresco-tcp", f"rig.port={port}", f"dt={dt}",
                                     f"duration={seconds}", f"mode={mode}", "max_consecutive_overruns=0",
                                     "metrics_start=0"])
    status = Run(cfg, out_dir=out).execute()
    if status["state"] != "completed":
        raise RuntimeError(f"{mode} run at dt = {dt} ended {status['state']}: {status['reason']}")
    return status["metrics"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="duration of each realtime run, s")
    ap.add_argument("--rates", default="250,500,1000,2000,4000", help="control rates to try, Hz")
    ap.add_argument("--exchanges", type=int, default=20000, help="steps of the bare round-trip loop")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    print(f"eadc-lab network rig bench: {os.cpu_count()} CPUs, Python {sys.version.split()[0]}")

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        emu = Emulator(1e-3)
        try:
            rtt = bare_round_trip(emu.port, args.exchanges)
            p50, p99, mx = percentiles_us(rtt[1000:])
            print(f"\nloopback round trip, bare loop ({args.exchanges} steps): "
                  f"p50 {p50:.0f} us, p99 {p99:.0f} us, max {mx:.0f} us")
            m = run_network(emu.port, 1e-3, 10.0, "fast", out)
            print(f"in a fast-mode run (sim3, 10000 steps, recorded): p50 {m['rtt_p50_us']:.0f} us, "
                  f"p99 {m['rtt_p99_us']:.0f} us, max {m['rtt_max_us']:.0f} us; "
                  f"{m['wall_s'] / 10000 * 1e6:.0f} us per step")
        finally:
            emu.stop()

        print(f"\nrealtime over the network rig, {args.seconds:g} s per rate (sim3, recorded):")
        head = (f"{'rate':>7} {'dt':>8} {'bare pacing':>12} {'network rig':>12} {'lateness p99':>13} "
                f"{'rtt p50':>8} {'rtt p99':>8}  holds")
        print(head)
        print(f"{'Hz':>7} {'us':>8} {'overrun %':>12} {'overrun %':>12} {'us':>13} {'us':>8} {'us':>8}")
        best, failed = None, False
        for rate in sorted(rates):
            dt = 1.0 / rate
            emu = Emulator(dt)
            try:
                bare = bare_overrun_pct(dt, args.seconds)
                m = run_network(emu.port, dt, args.seconds, "realtime", out)
            finally:
                emu.stop()
            holds = m["overrun_pct"] < HOLDS or m["overrun_pct"] <= bare + EXCESS
            failed = failed or not holds
            if not failed:
                best = rate  # this rate and every lower one held
            print(f"{rate:7.0f} {dt * 1e6:8.0f} {bare:12.3f} {m['overrun_pct']:12.3f} {m['lateness_p99_us']:13.0f} "
                  f"{m['rtt_p50_us']:8.0f} {m['rtt_p99_us']:8.0f}  {'yes' if holds else 'no'}")
        print(f"\nhighest rate holding its deadlines (< {HOLDS:g} % overruns, or <= bare pacing + {EXCESS:g} pp): "
              + (f"{best:.0f} Hz" if best else "none of those tried"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
