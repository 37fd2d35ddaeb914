"""Engine speed, measured against references taken in the same run.

    python bench/bench_engine.py [--repeats 3] [--realtime-seconds 10] [--only process ...]

1. the EKF's cost per step: the compiled kernel over a whole run, the
   compiled step called once per step from Python, and filterpy's
   ExtendedKalmanFilter (the reference backend);
2. case1 (10 s at dt = 0.1 ms, 100,000 steps): wall time and ratio to real
   time, with the full MCAP recording and with no recording;
3. what a user types, the ``eadc`` console script: ``eadc run --preset
   case1 --no-record --quiet`` as a whole process (warm numba and bytecode
   caches) minus numba's floor, a process calling one trivial cached kernel
   (goal: <= 0.35 s), and ``eadc run --preset case1 --quiet`` with its full
   recording (goal: 8x real time, 1.25 s for the 10 s), next to the
   interpreter's own start, ``python -c "import engine"`` and the import of
   the run path, alternated in the same run, with each one's difference to
   and ratio over the floor;
4. realtime mode at 1 kHz and 10 kHz: overrun fraction and p99 lateness of the
   loop (case1's rig, NS and EADC, recording on) next to a bare pacing loop
   (busy-waiting on the same clock, doing no work), the two alternated.

Medians of the repeats; this is a shared VM, so only same-run ratios mean much.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine import clock, estimator  # noqa: E402
from engine.presets import build_config  # noqa: E402
from engine.run import Run  # noqa: E402


def _sim1_data(n):
    cfg = build_config("sim1")
    rng = np.random.default_rng(1)
    r = 0.01 * rng.standard_normal(n)
    a = np.exp(-cfg.dt / cfg.rig.tau)
    y = np.zeros(n + 1)
    for i in range(n):
        y[i + 1] = a * y[i] + cfg.rig.k * (1 - a) * r[i]
    return cfg, r, y[1:] + 1e-5 * rng.standard_normal(n)


def bench_estimator(repeats: int) -> list[tuple[str, float]]:
    n, n_ref = 200_000, 5_000
    cfg, r, z = _sim1_data(n)
    par = estimator.make_par(cfg.estimator, cfg.dt)
    out = np.zeros((n, 5))
    x, P = estimator.initial_state(cfg.estimator)
    estimator.ekf_run(x, P, par, r[:10], z[:10], out)  # compile
    whole, per_step, ref = [], [], []
    for _ in range(repeats):
        x, P = estimator.initial_state(cfg.estimator)
        t0 = time.perf_counter()
        estimator.ekf_run(x, P, par, r, z, out)
        whole.append((time.perf_counter() - t0) / n)
        x, P = estimator.initial_state(cfg.estimator)
        step = estimator.ekf_step
        t0 = time.perf_counter()
        for i in range(n_ref * 10):
            step(x, P, par, r[i], z[i])
        per_step.append((time.perf_counter() - t0) / (n_ref * 10))
        f = estimator.FilterpyEKF(cfg.estimator, cfg.dt)
        t0 = time.perf_counter()
        for i in range(n_ref):
            f.step(r[i], z[i])
        ref.append((time.perf_counter() - t0) / n_ref)
    return [("EKF, whole run compiled (the loop's path)", statistics.median(whole)),
            ("EKF, compiled step called from Python", statistics.median(per_step)),
            ("EKF, filterpy ExtendedKalmanFilter", statistics.median(ref))]


def bench_case1(repeats: int) -> list[tuple[str, float]]:
    cfg = build_config("case1")
    Run(build_config("case1", sets=["duration=0.1"]), out_dir=None).execute()  # compile / load cache
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for record in (True, False):
            walls = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                Run(cfg, out_dir=tmp if record else None, record=record).execute()
                walls.append(time.perf_counter() - t0)
            rows.append((f"case1 100,000 steps, {'full recording' if record else '--no-record'}",
                         statistics.median(walls)))
    return rows


def _wall(cmd: list[str], cwd: str) -> float:
    return _times(cmd, cwd)[0]


def _times(cmd: list[str], cwd: str) -> tuple[float, float]:
    """Wall time of the process, and its CPU time (user + system, its
    children included): on this shared VM the CPU time moves less when
    other work takes the cores."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def eadc_script() -> str:
    """The ``eadc`` console script of this interpreter's environment (what a
    user types), run with this checkout first on PYTHONPATH."""
    script = Path(sys.executable).with_name("eadc")
    if not script.is_file():
        found = shutil.which("eadc")
        if found is None:
            sys.exit("bench_engine: no eadc console script beside this python or on PATH: install the project "
                     "(pip install -e .) in this environment")
        script = Path(found)
    return str(script)


FLOOR = "one trivial cached numba kernel (numba's floor)"
RUN_NO_RECORD = "eadc run --preset case1 --no-record --quiet"
RUN_RECORD = "eadc run --preset case1 --quiet, full recording"


def bench_process(repeats: int) -> list[tuple[str, float, float]]:
    """Whole processes, alternated; medians.  ``eadc`` is the console script a
    user types.  The first case1 run warms numba's caches; Python's bytecode
    cache of the project is written first, as any first import writes it (on
    a machine with PYTHONDONTWRITEBYTECODE set, as this VM, each start would
    otherwise compile the project's modules from source: about 0.2 s more)."""
    py = sys.executable
    eadc = eadc_script()
    import compileall

    for package in ("engine", "server"):
        compileall.compile_dir(str(ROOT / package), quiet=1)
    with tempfile.TemporaryDirectory() as tmp:
        record = [eadc, "run", "--preset", "case1", "--out", tmp, "--quiet"]
        no_record = [eadc, "run", "--preset", "case1", "--no-record", "--quiet"]
        _wall(record, tmp)
        # numba's own floor: any process that calls a cached kernel pays numba's
        # import and its one-off load of its typing and lowering registries
        Path(tmp, "trivial_kernel.py").write_text(
            "import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n")
        trivial = [py, "-c", "import trivial_kernel; trivial_kernel.f(1.0)"]
        _wall(trivial, tmp)
        commands = {
            "python -c pass (the interpreter)": [py, "-c", "pass"],
            FLOOR: trivial,
            "python -c 'import engine'": [py, "-c", "import engine"],
            "python -c 'import engine.run, engine.cli' (the run path)": [py, "-c", "import engine.run, engine.cli"],
            RUN_NO_RECORD: no_record,
            RUN_RECORD: record,
        }
        times = {name: [] for name in commands}
        for _ in range(repeats):
            for name, cmd in commands.items():
                times[name].append(_times(cmd, tmp))
    return [(name, statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for name, v in times.items()]


def bench_realtime(seconds: float, repeats: int) -> list[tuple]:
    """Bare pacing and the loop, alternated ``repeats`` times per rate (the
    VM's stolen time comes in bursts: alternating shares them out), medians."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (1_000, 10_000):
            dt = 1.0 / rate
            n = int(seconds * rate)
            bare, run = [], []
            for _ in range(repeats):
                late = np.zeros(n)
                over = clock.bare_pacing(n, dt, time.monotonic() + 0.001, late)
                bare.append((100.0 * over / n, float(np.percentile(late, 99) * 1e6)))
                cfg = build_config("case1", sets=[f"dt={dt}", f"duration={seconds}", "mode=realtime"])
                m = Run(cfg, out_dir=tmp).execute()["metrics"]
                run.append((float(m["overrun_pct"]), float(m["lateness_p99_us"])))
            med = lambda xs, i: statistics.median(x[i] for x in xs)
            rows.append((rate, (med(bare, 0), med(bare, 1)), (med(run, 0), med(run, 1)),
                         [round(b[0], 2) for b in bare], [round(r[0], 2) for r in run]))
    return rows


SECTIONS = ("estimator", "case1", "process", "realtime")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--realtime-seconds", type=float, default=10.0)
    ap.add_argument("--only", action="append", choices=SECTIONS,
                    help="run only this section (repeatable; default: all)")
    args = ap.parse_args()
    only = args.only or SECTIONS

    if "estimator" in only:
        est = bench_estimator(args.repeats)
        print("\n1. EKF cost per step (median of %d)" % args.repeats)
        print(f"  {'backend':<46} {'us/step':>9} {'x filterpy':>11}")
        ref = est[-1][1]
        for name, v in est:
            print(f"  {name:<46} {v * 1e6:9.3f} {ref / v:10.0f}x")

    if "case1" in only:
        print("\n2. case1: 10 s simulated at dt = 0.1 ms (median of %d)" % args.repeats)
        print(f"  {'run':<46} {'wall s':>9} {'x real time':>12}")
        for name, wall in bench_case1(args.repeats):
            print(f"  {name:<46} {wall:9.3f} {10.0 / wall:11.1f}x")

    if "process" in only:
        rows = bench_process(args.repeats)
        floor = {name: (wall, cpu) for name, wall, cpu in rows}[FLOOR]
        print("\n3. whole processes, warm caches, alternated (median of %d; CPU: user + system)" % args.repeats)
        print(f"  {'process':<58} {'wall s':>7} {'- floor':>8} {'/ floor':>8} {'CPU s':>7} {'- floor':>8} "
              f"{'x real time':>12}")
        for name, wall, cpu in rows:
            ratio = f"{10.0 / wall:11.1f}x" if "case1" in name else ""
            print(f"  {name:<58} {wall:7.3f} {wall - floor[0]:8.3f} {wall / floor[0]:8.2f} {cpu:7.3f} "
                  f"{cpu - floor[1]:8.3f} {ratio:>12}")
        wall = {name: wall for name, wall, _ in rows}[RUN_NO_RECORD]
        print(f"  goal: {RUN_NO_RECORD} minus numba's floor <= 0.35 s (wall): {wall - floor[0]:.3f} s")

    if "realtime" in only:
        print(f"\n4. realtime mode, {args.realtime_seconds:g} s per run, bare pacing loop and the loop alternated "
              f"{args.repeats} times (medians)")
        print(f"  {'rate':>7} {'bare overrun %':>15} {'loop overrun %':>15} {'diff (pp)':>10} "
              f"{'bare p99 us':>12} {'loop p99 us':>12}   each run's overrun %: bare / loop")
        for rate, bare, run, bare_all, run_all in bench_realtime(args.realtime_seconds, args.repeats):
            print(f"  {rate:>5} Hz {bare[0]:15.3f} {run[0]:15.3f} {run[0] - bare[0]:10.3f} {bare[1]:12.1f} "
                  f"{run[1]:12.1f}   {bare_all} / {run_all}")


if __name__ == "__main__":
    main()
