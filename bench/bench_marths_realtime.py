"""The maRTHS run in realtime beside a one-actuator realtime run, on this machine.

    python bench/bench_marths_realtime.py [--pairs 3] [--duration 5]

A maRTHS run (``--preset marths``, two actuators, dt = 1/1024 s) steps in
Python around the compiled skeleton, which paces it; sim3 (one actuator,
dt = 1 ms) runs wholly compiled without the GIL.  Runs alternate, sim3
then marths, ``--pairs`` times, each in a new process (``eadc run --json``,
the watchdog off so a busy moment does not end a run), and the table gives
per run the step's own time (rtt: read to write), the lateness of the
steps' starts after their release, and the late steps; then the medians
over the pairs and the ratio marths / sim3.  The machine is shared: read
the ratio, not the absolute figures.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from engine.recording import load

NO_WATCHDOG = ["--set", "max_consecutive_overruns=0", "--set", "max_overrun_fraction=1"]


def one(preset: str, duration: float, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-m", "engine.cli", "run", "--preset", preset, "--mode", "realtime",
                           "--set", f"duration={duration}", *NO_WATCHDOG, "--out", str(out), "--json"],
                          capture_output=True, text=True, check=True)
    status = json.loads(proc.stdout.strip().splitlines()[-1])
    s = load(status["recording"]).signals
    dt = float(np.median(np.diff(s["t"])))
    late = s["lateness"]
    # sim3's compiled simulated rig has no link and records rtt 0: no step time
    rtt = s["rtt"] if np.any(s["rtt"] > 0) else np.full(len(s["rtt"]), np.nan)
    return {"preset": preset, "dt_us": dt * 1e6, "rtt_p50_us": float(np.median(rtt)) * 1e6,
            "rtt_p99_us": float(np.percentile(rtt, 99)) * 1e6,
            "late_p50_us": float(np.median(late)) * 1e6, "late_p99_us": float(np.percentile(late, 99)) * 1e6,
            "late_max_ms": float(late.max()) * 1e3, "late_pct": 100.0 * float(np.mean(late > dt)),
            "state": status["state"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.pairs):
            for preset in ("sim3", "marths"):
                rows.append(one(preset, a.duration, Path(tmp) / f"{preset}-{i}"))
    keys = ("dt_us", "rtt_p50_us", "rtt_p99_us", "late_p50_us", "late_p99_us", "late_max_ms", "late_pct")
    print(f"{'run':<8}" + "".join(f"{k:>13}" for k in keys) + "  state")
    for r in rows:
        print(f"{r['preset']:<8}" + "".join(f"{r[k]:>13.3g}" for k in keys) + f"  {r['state']}")
    med = {p: {k: float(np.median([r[k] for r in rows if r["preset"] == p])) for k in keys} for p in ("sim3", "marths")}
    for p in ("sim3", "marths"):
        print(f"{'median ' + p:<8}" + "".join(f"{med[p][k]:>13.3g}" for k in keys))
    ratio = {k: med["marths"][k] / med["sim3"][k] if med["sim3"][k] > 0 else float("nan") for k in keys}
    print(f"{'marths/sim3':<8}" + "".join(f"{ratio[k]:>13.3g}" for k in keys))
    print(f"marths step: median {med['marths']['rtt_p50_us']:.0f} us of its {med['marths']['dt_us']:.0f} us "
          f"({100 * med['marths']['rtt_p50_us'] / med['marths']['dt_us']:.0f} % of dt), p99 "
          f"{med['marths']['rtt_p99_us']:.0f} us")


if __name__ == "__main__":
    main()
