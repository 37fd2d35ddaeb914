"""Tracking accuracy of every compensator on every preset, over rig seeds.

    python bench/bench_accuracy.py [--seeds 20] [--rows sim3,case1,...] [--compensators "eadc exact,ats"] [--full FILE.md]

For each row (every preset, and the near-fault pulse record through case1
and case2) and each compensator -- EADC with eq. (19) at alpha 10, 20 and
50 and with the exact inverse, alone and with the PI feedback, at the
robust defaults, ``none``, ``model-based``, ``polynomial`` and ``ats`` -- it
runs the row over ``rig.seed`` 1..N (fast mode, no recording) and reports
the median and worst of J1 (``delay_ms``; worst: the largest |J1|), J2
(``nrms_pct``) and J3 (``peak_pct``), metrics from the preset's
``metrics_start``, and the number of aborts.

The fixed compensators get the rig's true first-order lag at the test
frequency (``tau_true``, ``k_true`` of the rig: the first-order plant's own,
the servo-hydraulic and benchmark rigs' equivalent lag; 1 Hz for the
ground-motion rows): model-based uses it as its tau and k, polynomial and ATS
as their delay.  That is the best a fixed compensator can be given.

The summary table (printed, and in the README) marks per row the best J2
median and checks the issue's goals: EADC at its best alpha best or tied by
J2 (within 5 % relative or 0.05 percentage points), no EADC abort; and
per EADC variant, whether it alone is best or tied against every
compensator that is not an EADC on every row (a second table).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.presets import PRESETS, build_config  # noqa: E402
from engine.run import Run  # noqa: E402
from engine.signals import G, mavroeidis_papageorgiou  # noqa: E402

COMPENSATORS = ("eadc a10", "eadc a20", "eadc a50", "eadc exact", "eadc exact+pi",
                "none", "model-based", "polynomial", "ats")
EADC = tuple(c for c in COMPENSATORS if c.startswith("eadc"))
PULSE = {"peak_velocity": 0.45, "frequency": 1.5, "gamma": 2.0, "phase": 0.0, "t_peak": 3.0}


def pulse_file(folder: Path) -> Path:
    """The near-fault pulse (docs/adaptation.md) as a two-column text record in g."""
    gm = mavroeidis_papageorgiou(**PULSE, duration=10.0, dt=0.001)
    path = folder / "pulse.txt"
    np.savetxt(path, np.column_stack((gm.time, gm.acc / G)),
               header="t (s), a (g): Mavroeidis-Papageorgiou pulse, 0.45 m/s at 1.5 Hz, gamma 2")
    return path


def rows(pulse: Path) -> dict[str, tuple[str, list[str]]]:
    out = {name: (name, []) for name in PRESETS}
    out["case1 + pulse"] = ("case1", [f"excitation.file={pulse}"])
    out["case2 + pulse"] = ("case2", [f"excitation.file={pulse}"])
    return out


def truth(preset: str, sets: list[str]) -> tuple[float, float]:
    """The rig's first-order tau (s) and k at the test frequency (1 Hz for a ground motion)."""
    m = Run(build_config(preset, sets=sets + ["compensator.kind=none", "duration=0.2"]), out_dir=None).execute()
    return m["metrics"]["tau_true"], m["metrics"]["k_true"]


def compensator_sets(name: str, tau: float, k: float) -> list[str]:
    if name == "eadc exact":
        return ["compensator.kind=eadc", "compensator.inverse=exact"]
    if name == "eadc exact+pi":
        return ["compensator.kind=eadc", "compensator.inverse=exact", "compensator.feedback=pi"]
    if name.startswith("eadc"):
        return ["compensator.kind=eadc", "compensator.inverse=eq19", f"compensator.alpha={name.split('a')[-1]}"]
    if name == "none":
        return ["compensator.kind=none"]
    if name == "model-based":
        return ["compensator.kind=model-based", f"compensator.tau={tau:.6g}", f"compensator.k={k:.6g}"]
    return [f"compensator.kind={name}", f"compensator.delay={tau:.6g}"]


def measure(preset: str, sets: list[str], seeds: range) -> dict:
    j1, j2, j3, aborts = [], [], [], 0
    for seed in seeds:
        status = Run(build_config(preset, sets=sets + [f"rig.seed={seed}"]), out_dir=None).execute()
        if status["state"] != "completed":
            aborts += 1
            continue
        m = status["metrics"]
        j1.append(m["delay_ms"]), j2.append(m["nrms_pct"]), j3.append(m["peak_pct"])
    med = (lambda v: statistics.median(v) if v else None)
    return {"aborts": aborts, "J1": (med(j1), max(j1, key=abs) if j1 else None),
            "J2": (med(j2), max(j2) if j2 else None), "J3": (med(j3), max(j3) if j3 else None)}


def _f(v, digits=3):
    return "--" if v is None else f"{v:.{digits}g}"


def tied(a: float, b: float) -> bool:
    """Within 5 % relative or 0.05 percentage points."""
    return a <= b or a - b <= 0.05 or a <= 1.05 * b


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--rows", default=None, help="comma-separated row names (default: all)")
    ap.add_argument("--full", type=Path, default=None, help="also write the full table (J1, J2, J3) here")
    ap.add_argument("--compensators", default=None,
                    help=f"comma-separated compensators (default: all of {', '.join(COMPENSATORS)})")
    args = ap.parse_args()
    Run(build_config("sim3", sets=["duration=0.1"]), out_dir=None).execute()  # compile / load the kernels
    t0 = time.perf_counter()
    chosen = args.compensators.split(",") if args.compensators else list(COMPENSATORS)
    unknown = [c for c in chosen if c not in COMPENSATORS]
    if unknown:
        ap.error(f"unknown compensator {', '.join(unknown)}: allowed {', '.join(COMPENSATORS)}")
    results: dict[str, dict[str, dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        table = rows(pulse_file(Path(tmp)))
        names = args.rows.split(",") if args.rows else list(table)
        for row in names:
            preset, sets = table[row]
            tau, k = truth(preset, sets)
            results[row] = {c: measure(preset, sets + compensator_sets(c, tau, k), range(1, args.seeds + 1))
                            for c in chosen}
            print(f"{row}: done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    print(f"J2 (nrms_pct), median over rig.seed 1-{args.seeds}; [n] aborts; best of the row in bold\n")
    print("| run | " + " | ".join(chosen) + " | EADC best or tied |")
    print("|---|" + "---|" * (len(chosen) + 1))
    for row, res in results.items():
        done = {c: r["J2"][0] for c, r in res.items() if r["J2"][0] is not None and r["aborts"] == 0}
        best = min(done.values()) if done else None
        eadc = min((done[c] for c in EADC if c in done), default=None)
        cells = []
        for c in chosen:
            r = res[c]
            text = _f(r["J2"][0]) + (f" [{r['aborts']}]" if r["aborts"] else "")
            cells.append(f"**{text}**" if done.get(c) == best else text)
        verdict = "--" if eadc is None else ("yes" if tied(eadc, best) else f"no ({eadc / best:.2f}x)")
        print(f"| {row} | " + " | ".join(cells) + f" | {verdict} |")
    print("\nEach EADC variant against the best compensator that is not an EADC (J2 median; best or tied: "
          "5 %, 0.05 pp; a row where the variant aborts or every other compensator does is marked)\n")
    variants = [c for c in EADC if c in chosen]
    print("| run | " + " | ".join(variants) + " |")
    print("|---|" + "---|" * len(variants))
    for row, res in results.items():
        others = [r["J2"][0] for c, r in res.items() if c not in EADC and r["aborts"] == 0 and r["J2"][0] is not None]
        rival = min(others, default=None)
        cells = []
        for c in variants:
            r = res[c]
            if r["aborts"]:
                cells.append(f"[{r['aborts']}] aborts")
            elif rival is None:
                cells.append("-- (no rival completes)")
            else:
                v = r["J2"][0]
                cells.append("yes" if tied(v, rival) else f"no ({v / rival:.2f}x)")
        print(f"| {row} | " + " | ".join(cells) + " |")
    if args.full:
        lines = ["# Tracking accuracy of every compensator on every preset", "",
                 f"`python bench/bench_accuracy.py --full {args.full}` ({time.perf_counter() - t0:.0f} s): every "
                 f"row and compensator over `rig.seed` 1-{args.seeds}, fast mode; J1 = `delay_ms`, J2 = `nrms_pct`, "
                 "J3 = `peak_pct` from the preset's `metrics_start`; the worst J1 is the largest |J1|.  The fixed "
                 "compensators get the rig's true first-order lag at the test frequency (1 Hz for the "
                 "ground-motion rows).  `eadc aN`: eq. (19) at alpha N; `eadc exact`: `compensator.inverse=exact`; "
                 "`eadc exact+pi`: and `compensator.feedback=pi` (docs/adaptation.md, section 4).  Summary and goals: "
                 "README, \"Adaptation that never makes a test worse\".",
                 "", "| run | compensator | aborts | J1 ms median / worst | J2 % median / worst | J3 % median / worst |",
                 "|---|---|---|---|---|---|"]
        for row, res in results.items():
            for c, r in res.items():
                lines.append(f"| {row} | {c} | {r['aborts']} | " + " | ".join(
                    f"{_f(r[j][0])} / {_f(r[j][1])}" for j in ("J1", "J2", "J3")) + " |")
        args.full.write_text("\n".join(lines) + "\n")
    print(f"\n{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
