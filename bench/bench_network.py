"""The network rig on this machine: the loopback round trip of one step's
exchange, and the rates at which realtime mode holds its deadlines over it,
each next to a reference measured in the same run.  A benchmark, not a test.

    python bench/bench_network.py [--seconds 3] [--rates 500,1000,2000,4000,10000] [--exchanges 20000]

1. Round trip: ``OpenFrescoRig.read`` (getDaqResponse and its reply, timed
   inside the compiled exchange) then ``write`` (setTrialResponse), against
   ``eadc rig-emulator`` in its own process, for a polled and a blocking
   receive on each side (``rig.poll``, ``rig-emulator --receive``); p50 /
   p99 / max.  Goal: p99 <= 50 us.
2. Realtime: sim3 over the network rig at each rate (dt = 1 / rate, the
   emulator's dt the same), recorded, the watchdog off; the fraction of steps
   that overran, next to ``engine.clock.bare_pacing`` (a paced loop doing no
   work) at the same dt, measured just before in the same process.  A rate
   holds when the network rig overran on no more than 0.5 percentage points
   above the bare loop (goals: 2 kHz and 4 kHz; stretch: 10 kHz, the paper's
   dt).  Two layouts of the two cores:

   * shared: the client polls for its replies (the default ``rig.poll``), the
     emulator sleeps in poll(2), the OS places every thread;
   * pinned: the loop's thread alone on CPU 0 (``loop_cpu = 0``), the
     emulator polling on CPU 1 (``taskset``), the drain thread moved to CPU 1;
   * pin-rt: as pinned, the emulator asleep in poll(2) at real-time priority
     (``chrt -f 50``), so it preempts the drain thread the moment a message
     comes (as root only).

   Also shown: the worst lateness, how far the schedule stretched (late steps
   re-anchor it) and the smallest gap between two step starts (never below
   dt / 2: time is never compressed).
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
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

EXCESS = 0.5   # percentage points above the bare pacing loop that still "hold"
RTT_GOAL_US = 50.0


class Emulator:
    """``eadc rig-emulator`` serving sim3's rig at dt, optionally on one CPU."""

    def __init__(self, dt: float, receive: str = "block", cpu: int | None = None, rt: bool = False):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        cmd = [sys.executable, "-m", "engine.cli", "rig-emulator", "--port", "0", "--preset", "sim3",
               "--set", f"dt={dt}", "--receive", receive]
        if cpu is not None:
            cmd = ["taskset", "-c", str(cpu), *cmd]
        if rt:   # real-time priority (SCHED_FIFO): it preempts the drain thread the moment a message comes
            cmd = ["chrt", "-f", "50", *cmd]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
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


def bare_round_trip(port: int, n: int, poll: bool) -> np.ndarray:
    rig = OpenFrescoRig.connect("127.0.0.1", port, poll=poll)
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


def run_network(port: int, dt: float, seconds: float, out: Path, *sets: str) -> dict:
    cfg = build_config("sim3", sets=["rig.kind=openfresco-tcp", f"rig.port={port}", f"dt={dt}",
                                     f"duration={seconds}", "mode=realtime", "max_consecutive_overruns=0",
                                     "max_overrun_fraction=1", "metrics_start=0", *sets])
    status = Run(cfg, out_dir=out).execute()
    if status["state"] != "completed":
        raise RuntimeError(f"run at dt = {dt} ended {status['state']}: {status['reason']}")
    return status["metrics"]


def round_trips(n: int) -> None:
    print(f"\n1. loopback round trip of one exchange, bare loop ({n} steps; goal p99 <= {RTT_GOAL_US:g} us)")
    print(f"{'client':>8} {'emulator':>9} {'p50 us':>8} {'p99 us':>8} {'max us':>8}  goal")
    for client_poll, receive in ((True, "block"), (False, "block"), (True, "poll"), (False, "poll")):
        emu = Emulator(1e-3, receive=receive, cpu=1 if receive == "poll" else None)
        try:
            rtt = bare_round_trip(emu.port, n, client_poll)
        finally:
            emu.stop()
        p50, p99, mx = percentiles_us(rtt[min(1000, n // 10):])
        print(f"{'poll' if client_poll else 'block':>8} {receive:>9} {p50:8.1f} {p99:8.1f} {mx:8.0f}  "
              f"{'met' if p99 <= RTT_GOAL_US else 'missed'}")


LAYOUTS = {
    # name: (emulator receive, emulator CPU, emulator SCHED_FIFO, the loop's CPU)
    "shared": ("block", None, False, None),
    "pinned": ("poll", 1, False, 0),
    "pin-rt": ("block", 1, True, 0),
}


def realtime(rates: list[float], seconds: float, out: Path) -> None:
    print(f"\n2. realtime over the network rig, {seconds:g} s per rate (sim3, recorded, watchdog off); "
          f"holds: overruns <= bare + {EXCESS:g} pp; bare pacing measured just before, on the loop's CPU")
    print("   shared: the OS places every thread, the emulator sleeps for each message; pinned: the loop alone "
          "on CPU 0,\n   the emulator polling on CPU 1 with the drain; pin-rt: the same with the emulator "
          "asleep at SCHED_FIFO priority")
    print(f"{'rate':>6} {'layout':>7} {'bare %':>7} {'net %':>7} {'holds':>5} {'late p99':>9} {'late max':>9} "
          f"{'stretch %':>9} {'min gap':>8} {'rtt p50':>8} {'rtt p99':>8}")
    print(f"{'Hz':>6} {'':>7} {'overrun':>7} {'overrun':>7} {'':>5} {'us':>9} {'us':>9} {'':>9} {'/ dt':>8} "
          f"{'us':>8} {'us':>8}")
    every_cpu = os.sched_getaffinity(0)
    pin = shutil.which("taskset") is not None and {0, 1} <= every_cpu
    rt = pin and shutil.which("chrt") is not None and os.geteuid() == 0
    layouts = [name for name in LAYOUTS if name == "shared" or (pin and name == "pinned") or (rt and name == "pin-rt")]
    for rate in sorted(rates):
        dt = 1.0 / rate
        for layout in layouts:
            receive, emu_cpu, fifo, loop_cpu = LAYOUTS[layout]
            emu = Emulator(dt, receive=receive, cpu=emu_cpu, rt=fifo)
            try:
                if loop_cpu is not None:
                    os.sched_setaffinity(0, {loop_cpu})
                bare = bare_overrun_pct(dt, seconds)
                if loop_cpu is not None:
                    os.sched_setaffinity(0, every_cpu - {loop_cpu})   # this thread drains: off the loop's CPU
                m = run_network(emu.port, dt, seconds, out, *([f"loop_cpu={loop_cpu}"] if loop_cpu is not None else []))
            finally:
                emu.stop()
                os.sched_setaffinity(0, every_cpu)
            holds = m["overrun_pct"] <= bare + EXCESS
            print(f"{rate:6.0f} {layout:>7} {bare:7.2f} {m['overrun_pct']:7.2f} {'yes' if holds else 'no':>5} "
                  f"{m['lateness_p99_us']:9.0f} {m['lateness_max_us']:9.0f} {m['stretched_pct']:9.2f} "
                  f"{m['min_step_gap_us'] * 1e-6 / dt:8.2f} {m['rtt_p50_us']:8.1f} {m['rtt_p99_us']:8.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="duration of each realtime run, s")
    ap.add_argument("--rates", default="500,1000,2000,4000,10000", help="control rates to try, Hz")
    ap.add_argument("--exchanges", type=int, default=20000, help="steps of each bare round-trip loop")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    print(f"eadc-lab network rig bench: {os.cpu_count()} CPUs, Python {sys.version.split()[0]}, "
          f"load average {load:.2f} at the start")
    round_trips(args.exchanges)
    with tempfile.TemporaryDirectory() as tmp:
        realtime([float(r) for r in args.rates.split(",")], args.seconds, Path(tmp))
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
