"""Start-up of the EADC at the estimator settings a user gets, over rig seeds
(issue 9, item 1; docs/adaptation.md).

    python bench/bench_startup.py [--seeds 20] [--rig-seeds 100] [--duration 6] [--variant exact+pi]

Each scenario starts from sim3's estimator settings (tau0 10 ms, k0 1, the
default P0) and varies only ``rig.seed`` (the noise on y):

* the first-order rig, sim3's sine (0.05 m, 2 Hz, faded in over 0.5 s) with
  1e-5 m noise, for tau in {5, 10, 20, 40, 80} ms and k in {0.8, 1.0, 1.2};
* the servo-hydraulic rig (Kp 800, the isolator), sim3's settings at 1 Hz
  (test-c's motion) with 1e-5 m noise;
* the benchmark rig (the ``benchmark`` preset).

Per scenario and seed, four runs (fast mode, no recording): the robust
defaults; the paper's algorithm (``estimator.min_excitation=0``,
``estimator.hold_on_saturation=false``, ``compensator.max_adapt_rate=0``);
the paper's algorithm with the tuned prior (P0 = [1e-6, 1e-4, 1e-4], tau0 and
k0 at the rig's true values); and the ideal fixed compensator
(``model-based`` at the true tau and k), which tells whether a trip is one
the commanded motion itself justifies: it trips the same interlock with the
right compensation.  J2 = nrms_pct from t = 2 s, at alpha 10.

``--variant`` runs the three EADC runs with eq. (19) (``eq19``, the
default), the exact inverse (``exact``) or the exact inverse with the PI
feedback (``exact+pi``); the ideal fixed compensator stays eq. (19)'s law.
"""
from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.presets import build_config  # noqa: E402
from engine.run import Run  # noqa: E402

PAPER = ["estimator.min_excitation=0", "estimator.hold_on_saturation=false", "compensator.max_adapt_rate=0"]
TIGHT = "estimator.P0=[1e-6,1e-4,1e-4]"
VARIANTS = {"eq19": [], "exact": ["compensator.inverse=exact"],
            "exact+pi": ["compensator.inverse=exact", "compensator.feedback=pi"]}


def scenarios():
    """(name, preset, sets, true tau, true k); truth None: read from the rig."""
    out = []
    for tau in (0.005, 0.010, 0.020, 0.040, 0.080):
        for k in (0.8, 1.0, 1.2):
            out.append((f"first-order tau {tau * 1e3:g} ms, k {k:g}", "sim3",
                        [f"rig.tau={tau}", f"rig.k={k}", "rig.noise_rms=1e-5"], tau, k))
    out.append(("servo-hydraulic (Kp 800, 1 Hz)", "sim3",
                ["rig.kind=servo-hydraulic", "excitation.frequency=1.0", "rig.noise_rms=1e-5"], None, None))
    out.append(("benchmark", "benchmark", [], None, None))
    return out


def run(preset: str, sets: list[str]) -> tuple[str, str, float | None, dict]:
    """(state, the interlock that tripped or '', J2, metrics)."""
    status = Run(build_config(preset, sets=sets), out_dir=None).execute()
    reason = status["reason"] or ""
    trip = ""
    if status["state"] == "aborted":
        trip = reason.split(" exceeds ")[0].removeprefix("interlock: ").split(" = ")[0] if "interlock" in reason else reason
    m = status["metrics"]
    return status["state"], trip, m.get("nrms_pct") if status["state"] == "completed" else None, m


def truth(preset: str, sets: list[str]) -> tuple[float, float]:
    """The rig's equivalent first-order tau and k at the test frequency (metrics tau_true, k_true)."""
    m = run(preset, sets + ["compensator.kind=none", "duration=0.5"])[3]
    return m["tau_true"], m["k_true"]


def sweep(name, preset, sets, tau, k, seeds, duration, variant=()):
    base = sets + [f"duration={duration}"]
    if tau is None:
        tau, k = truth(preset, sets)
    tuned = [TIGHT, f"estimator.tau0={tau:.6g}", f"estimator.k0={k:.6g}"]
    ideal = ["compensator.kind=model-based", f"compensator.tau={tau:.6g}", f"compensator.k={k:.6g}"]
    rows = {"robust": [], "paper": [], "tuned": [], "ideal": []}
    for seed in seeds:
        s = [f"rig.seed={seed}"]
        rows["robust"].append(run(preset, base + list(variant) + s))
        rows["paper"].append(run(preset, base + list(variant) + PAPER + s))
        rows["tuned"].append(run(preset, base + list(variant) + PAPER + tuned + s))
        rows["ideal"].append(run(preset, base + ideal + s))
    return tau, k, rows


def summary(rows):
    """Aborts split into the estimator's or compensator's and those the motion
    justifies (the ideal compensator trips the same interlock on that seed)."""
    out = {}
    for label in ("robust", "paper", "tuned"):
        own, justified = collections.Counter(), collections.Counter()
        for (state, trip, _, _), (i_state, i_trip, _, _) in zip(rows[label], rows["ideal"]):
            if state == "completed":
                continue
            (justified if i_state != "completed" and i_trip == trip else own)[trip] += 1
        j2 = [r[2] for r in rows[label] if r[2] is not None]
        out[label] = (own, justified, statistics.median(j2) if j2 else None, max(j2) if j2 else None)
    return out


def _counts(c: collections.Counter) -> str:
    return ", ".join(f"{n} {what}" for what, n in c.items()) if c else "0"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="rig seeds per first-order plant")
    ap.add_argument("--rig-seeds", type=int, default=100, help="rig seeds on the servo-hydraulic and benchmark rigs")
    ap.add_argument("--duration", type=float, default=6.0, help="s of each run (metrics from 2 s)")
    ap.add_argument("--variant", choices=list(VARIANTS), default="eq19",
                    help="the EADC's inverse and feedback (module docstring)")
    args = ap.parse_args()
    Run(build_config("sim3", sets=["duration=0.1"]), out_dir=None).execute()  # compile / load the kernels
    t0 = time.perf_counter()
    print("| rig | seeds | aborts, paper's algorithm | aborts, robust defaults | trips the motion justifies "
          "(robust) | J2 robust, median / worst | J2 tuned prior, median | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for name, preset, sets, tau, k in scenarios():
        n = args.seeds if name.startswith("first-order") else args.rig_seeds
        tau, k, rows = sweep(name, preset, sets, tau, k, range(1, n + 1), args.duration, VARIANTS[args.variant])
        s = summary(rows)
        own_p, just_p, _, _ = s["paper"]
        own_r, just_r, j2_r, worst_r = s["robust"]
        j2_t = s["tuned"][2]
        ratio = f"{j2_r / j2_t:.3f}" if j2_r and j2_t else "--"
        fmt = (lambda v: f"{v:.3f} %" if v is not None else "--")
        print(f"| {name} | {n} | {sum(own_p.values()) + sum(just_p.values())} ({_counts(own_p + just_p)}) | "
              f"{sum(own_r.values())} ({_counts(own_r)}) | {sum(just_r.values())} ({_counts(just_r)}) | "
              f"{fmt(j2_r)} / {fmt(worst_r)} | {fmt(j2_t)} | {ratio} |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
