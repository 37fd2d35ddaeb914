"""The maRTHS benchmark in fast mode: J1-J10, the synchronisation figures and
the realizable verdict for every compensator, on each record, nominal plant
plus uncertain draws, then the issue's goals checked, and the time a
simulated second costs.

    python bench/bench_marths.py [--seeds 10 | --quick] [--seconds 0] [--records PATH ...] [--alpha A1 A2 | auto]

The loop is ``engine.marths.trial.simulate`` (not realtime, not a run): a
record at 0.4 of its amplitude with 10 s of rest after it, the 29-DOF
numerical substructure -> targets -> strokes -> the compensator of both
actuators -> the 2 x 2 plant -> measured strokes -> (X, theta) -> the
physical frame's restoring force back.  Records: the benchmark's own El
Centro, Kobe and Morgan Hill, embedded (``excitation.record``: el-centro,
kobe, morgan-hill; each up to its last sample, its free decay included),
or PEER .AT2 files given by path (10 s of rest added after them).
Compensators (``trial.COMPENSATORS``): ``none``; ``eadc``, the paper's,
decentralised (one EKF (tau_i, k_i) and one eq. (19) per actuator);
``coupled``, one EKF of the lags and the 2 x 2 gain matrix, K_hat^-1 then
eq. (19) per actuator; ``rls-fir``, RoDeAC's 4-tap FIR adapted by RLS,
calibrated offline on trials without compensation at 0.2 and 0.6 of each
record (the repository's intensities other than the test's 0.4), nominal
plant, first 20 s.  The nominal trial's noise is seeded with 123 as the
benchmark's; draw s uses plant seed s and noise seed 123 + s.

Per compensator the table gives the nominal trial, the median over the
draws 1..seeds (the benchmark reports means; medians resist one bad draw)
and the worst trial of all (largest |value|).  J1, J4 in ms, sync and the
DOF delays in samples, the others in %.  The first column, ``ideal``, is
the floor: perfect actuators (strokes = commands, no noise), where what is
left of J7-J10 is the models' difference, not tracking.  The time per
simulated second is beside the reference structure's alone on the same
record, measured in this run: a shared VM, so only the ratio means much.
``--alpha A1 A2``: eq. (19)'s alpha of each actuator in both EADCs (the
paper's 10 and 10 by default); ``--alpha auto``: each EADC's own, chosen
offline on the RLS-FIR's calibration trials of every record
(``engine.marths.alpha.choose``), printed before the tables.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.marths import alpha as alpha_choice
from engine.marths import criteria, plant, rls_fir, trial

RECORDS = ["el-centro", "kobe", "morgan-hill"]
COMPENSATORS = trial.COMPENSATORS
ROWS = [("J1", 2, "ms"), ("J2", 2, "%"), ("J3", 2, "%"), ("J4", 2, "ms"), ("J5", 2, "%"), ("J6", 2, "%"),
        ("J7", 2, "%"), ("J8", 4, "%"), ("J9", 2, "%"), ("J10", 4, "%"), ("sync", 1, "sa"),
        ("dof_delay", 2, "sa")]
PARTS = {1: ("2-1",), 2: ("1", "2"), 4: ("x2", "th2", "x3", "th3")}
# J5-J7, J9 and the DOF delays: X and theta of the interface; J1-J4: actuators 1 and 2
DOF_ROWS = ("J5", "J6", "J7", "J9", "dof_delay")
TIE = 0.05
"""The goals' tie: within 5 % of the best."""


def label(name: str, width: int, i: int) -> str:
    part = ("X", "th")[i] if name in DOF_ROWS else PARTS[width][i]
    return f"{'Jdof' if name == 'dof_delay' else name},{part}"


def value(J: dict, name: str, i: int) -> float:
    v = J[name][i]
    return v * 1e3 if name in ("J1", "J4") else v


def worst(values) -> float:
    return max(values, key=abs)


def run_record(path: Path, seeds: list, seconds: float, alphas: dict) -> dict:
    """Every compensator's trials on one record (``alphas``: each
    compensator's alpha pair, the EADCs'); returns what the tables print."""
    xg = trial.ground_motion(path)
    if seconds > 0:
        xg = xg[:int(seconds / plant.DT)]
    simulated = (xg.size - 1) * plant.DT
    t0 = time.perf_counter()
    ref = trial.reference_response(xg)
    ref_cost = (time.perf_counter() - t0) / simulated
    at_one = trial.ground_motion(path, scale=1.0)
    calibration = rls_fir.calibrate(trial.calibration_trials([at_one]))
    floor = criteria.evaluate(trial.simulate(xg, "none", with_reference=ref, ideal=True).trial)
    out = {"path": path, "simulated": simulated, "ref_cost": ref_cost, "floor": floor, "J": {}, "cost": {},
           "volts": {}, "aborts": {}, "calibration": calibration}
    for comp in COMPENSATORS:
        out["J"][comp], out["cost"][comp], out["volts"][comp], out["aborts"][comp] = [], [], [], 0
        for seed in seeds:
            t0 = time.perf_counter()
            try:
                r = trial.simulate(xg, comp, seed=seed, noise_seed=123 + (seed or 0), with_reference=ref,
                                   calibration=calibration, alpha=alphas.get(comp, trial.ALPHA))
            except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
                print(f"  abort: {comp}, seed {seed}: {exc}", file=sys.stderr)
                out["aborts"][comp] += 1
                continue
            out["cost"][comp].append((time.perf_counter() - t0) / simulated)
            if not np.all(np.isfinite(r.trial.xa_m)):
                out["aborts"][comp] += 1
                continue
            out["J"][comp].append(criteria.evaluate(r.trial))
            out["volts"][comp].append(r.trial.volts)
    return out


def print_table(res: dict, n_draws: int) -> None:
    print(f"maRTHS, {res['path'].name} x 0.4, {res['simulated']:.1f} s simulated at fs = 1024 Hz, "
          f"nominal + {n_draws} draws")
    head = f"{'criterion':<13}{'ideal':>7}" + "".join(f"{c + ' ' + s:>12}" for c in COMPENSATORS
                                                      for s in ("nom", "med", "wst"))
    print(head)
    print("-" * len(head))
    for name, width, unit in ROWS:
        for i in range(width):
            cells = f"{value(res['floor'], name, i):>7.2f}"
            for comp in COMPENSATORS:
                vals = [value(J, name, i) for J in res["J"][comp]]
                if not vals:
                    cells += f"{'-':>12}" * 3
                    continue
                med = statistics.median(vals[1:]) if len(vals) > 1 else vals[0]
                cells += f"{vals[0]:>12.2f}{med:>12.2f}{worst(vals):>12.2f}"
            print(f"{label(name, width, i) + ' ' + unit:<13}{cells}")
    print("-" * len(head))
    print(f"{'realizable':<20}" + "".join(f"{criteria.realizable(res['volts'][c])!s:>36}" for c in COMPENSATORS))
    print(f"{'max |V|':<20}" + "".join(f"{max(np.abs(v).max() for v in res['volts'][c]):>36.3f}"
                                       for c in COMPENSATORS))
    print(f"{'aborts':<20}" + "".join(f"{res['aborts'][c]:>36d}" for c in COMPENSATORS))
    theta0 = res["calibration"].theta0
    print(f"rls-fir calibration theta0: actuator 1 {np.round(theta0[0], 3)}, actuator 2 {np.round(theta0[1], 3)}")
    print()


def goals(results: list[dict]) -> list[tuple[str, bool, str]]:
    """The issue's goals over every record: (goal, met, the figures)."""
    out = []
    aborts = sum(r["aborts"][c] for r in results for c in COMPENSATORS)
    out.append(("zero aborts", aborts == 0, f"{aborts} aborted trials"))
    for c in COMPENSATORS:
        ok = all(criteria.realizable(r["volts"][c]) for r in results)
        out.append((f"realizable on every trial: {c}", ok, ""))
    for r in results:
        for name, i in (("J2", 0), ("J2", 1), ("J7", 0), ("J7", 1)):
            med = {c: statistics.median(value(J, name, i) for J in r["J"][c]) for c in COMPENSATORS}
            best = min(med.values())
            ok = med["coupled"] <= best * (1 + TIE)
            figures = ", ".join(f"{c} {v:.2f}" for c, v in med.items())
            out.append((f"{r['path'].name}: coupled best or tied (5 %) on {label(name, 2, i)}", ok,
                        f"medians of all trials: {figures}"))
        sync = [abs(J["sync"][0]) for J in r["J"]["coupled"]]
        out.append((f"{r['path'].name}: inter-actuator delay <= 1 sample (coupled, every trial)", max(sync) <= 1,
                    f"|sync| worst {max(sync):.0f}, median {statistics.median(sync):.0f} samples"))
    return out


def choose_alphas(records: list[Path]) -> dict:
    """Each EADC's alpha pair, chosen on the calibration trials of every
    record (the RLS-FIR's: 0.2 and 0.6 of the record, nominal plant, first
    20 s); prints every pair tried."""
    cal = trial.calibration_records([trial.ground_motion(p, scale=1.0) for p in records])
    out = {}
    for comp in ("eadc", "coupled"):
        t0 = time.perf_counter()
        choice = alpha_choice.choose(cal, comp)
        print(f"alpha chosen offline for {comp} on {len(cal)} calibration trials ({time.perf_counter() - t0:.0f} s):")
        for (a1, a2), sc in choice.scores.items():
            mark = "  <- chosen" if (a1, a2) == choice.alpha else ""
            print(f"  alpha {a1:>4g} {a2:>4g}: mean J2 {sc.j2_mean:6.2f} %, out of sync {sc.out_of_sync} "
                  f"of {len(cal)}, worst sync {sc.sync_worst:+.0f} samples{mark}")
        out[comp] = choice.alpha
    return out


class _record(str):
    """A record: an embedded one's name or a file's path; ``name`` to print."""

    @property
    def name(self) -> str:
        return Path(self).name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="uncertain plant draws 1..seeds (default 10)")
    ap.add_argument("--quick", action="store_true", help="2 draws instead of --seeds")
    ap.add_argument("--seconds", type=float, default=0.0, help="only the record's first seconds (0: all)")
    ap.add_argument("--records", type=_record, nargs="+", default=[_record(r) for r in RECORDS],
                    help="the benchmark's records by name (default: el-centro kobe morgan-hill) or PEER .AT2 paths")
    ap.add_argument("--alpha", nargs="+", default=[str(a) for a in trial.ALPHA], metavar="A",
                    help="eq. (19)'s alpha of actuator 1 and 2 in both EADCs (default: the paper's 10 10), "
                         "or 'auto': each EADC's own, chosen on the calibration trials")
    args = ap.parse_args(argv)
    if args.alpha != ["auto"]:
        try:
            pair = tuple(float(a) for a in args.alpha)
        except ValueError:
            pair = ()
        if len(pair) != 2 or min(pair) <= 1:
            ap.error(f"--alpha {' '.join(args.alpha)}: give two numbers above 1 (actuator 1's and 2's; "
                     "eq. (19)'s alpha, compensator.alpha's range) or 'auto'")
    n_draws = 2 if args.quick else args.seeds
    seeds = [None, *range(1, n_draws + 1)]
    # numba compiles (or loads) the estimator and compensator kernels once, outside the timing
    for comp in ("eadc", "coupled"):
        trial.simulate(np.zeros(64), comp, with_reference=False)

    alphas = choose_alphas(args.records) if args.alpha == ["auto"] else \
        dict.fromkeys(("eadc", "coupled"), pair)
    for comp, (a1, a2) in alphas.items():
        print(f"eq. (19)'s alpha, {comp}: actuator 1 {a1:g}, actuator 2 {a2:g}")
    print()
    results = [run_record(p, seeds, args.seconds, alphas) for p in args.records]
    for res in results:
        print_table(res, n_draws)
    print("goals")
    for goal, ok, figures in goals(results):
        print(f"  [{'met' if ok else 'NOT met'}] {goal}" + (f"  ({figures})" if figures else ""))
    print()
    print("time per simulated second (median of the trials), against the reference structure alone")
    print(f"{'record':<14}{'loop':<22}{'s / s':>10}{'x reference':>14}")
    for res in results:
        name = res["path"].name
        print(f"{name:<14}{'reference structure':<22}{res['ref_cost']:>10.4f}{1.0:>14.2f}")
        for comp in COMPENSATORS:
            c = statistics.median(res["cost"][comp])
            print(f"{name:<14}{'trial, ' + comp:<22}{c:>10.4f}{c / res['ref_cost']:>14.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
