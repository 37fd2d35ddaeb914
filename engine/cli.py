"""The ``eadc`` command line: presets, run, report, recover, export,
retention, rig-emulator, rehearse, campaign, calibrate, campaign-report.

``build_parser(*extensions)`` lets another layer (the server) add its own
sub-commands to the same parser without the engine importing it: each
extension is called with the sub-parsers object.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from .config import ConfigError
from .presets import DESCRIPTIONS, PRESETS, build_config
from .toml_file import read_toml

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_STOPPED, EXIT_ABORTED = 0, 1, 2, 3, 4
_EXIT = {"completed": EXIT_OK, "stopped": EXIT_STOPPED, "aborted": EXIT_ABORTED, "failed": EXIT_FAILED}


def _err(message: str) -> None:
    print(f"eadc: {message}", file=sys.stderr)


def load_config_file(path: str) -> dict:
    """A TOML file holding any part of the run config (and optionally
    ``preset``): read within the limits of ``engine.toml_file``, the one
    reader of every TOML file a user names."""
    return read_toml(path, what="config file", key="--config")


def cmd_presets(args) -> int:
    width = max(map(len, PRESETS))
    for name in PRESETS:
        print(f"{name:<{width}}  {DESCRIPTIONS.get(name, '')}")
    return EXIT_OK


def _progress_bar(run, stream) -> None:
    width = 30
    while run.state in ("created", "running"):
        p = run.progress
        s = run.status()
        latest = s["latest"]
        est = f" tau_hat={latest['tau_hat'] * 1e3:6.2f} ms k_hat={latest['k_hat']:.4f}" if latest else ""
        bar = "#" * int(p * width)
        stream.write(f"\r[{bar:<{width}}] {p * 100:5.1f}%  t={s['simulated_s']:7.2f} s{est}")
        stream.flush()
        time.sleep(0.1)
    stream.write("\r" + " " * 90 + "\r")
    stream.flush()


def format_metrics(metrics: dict) -> str:
    rows = [
        ("delay of y behind d", "delay_ms", "ms"), ("NRMS tracking error", "nrms_pct", "%"),
        ("peak tracking error", "peak_pct", "%"), ("tau_hat (final)", "tau_hat", "s"),
        ("tau (true)", "tau_true", "s"), ("tau_hat settles (2 %)", "tau_hat_settle_s", "s"),
        ("k_hat (final)", "k_hat", ""), ("k (true)", "k_true", ""),
        ("k_hat settles (2 %)", "k_hat_settle_s", "s"), ("peak ground acceleration", "pga", "m/s^2"),
        ("peak base acceleration", "peak_base_acceleration", "m/s^2"),
        ("peak isolator displacement", "peak_isolator_displacement", "m"),
        ("stability margin (least)", "stability_margin", ""),
        # a run with two actuators (rig.kind = marths): the benchmark's criteria
        ("J1 delay, actuator 1", "J1_1", "s"), ("J1 delay, actuator 2", "J1_2", "s"),
        ("J2 NRMS, actuator 1", "J2_1", "%"), ("J2 NRMS, actuator 2", "J2_2", "%"),
        ("inter-actuator delay", "sync", "samples"),
        ("J5 NRMS of X (imposed)", "J5_X", "%"), ("J5 NRMS of theta", "J5_theta", "%"),
        ("J7 NRMS of X vs reference", "J7_X", "%"), ("J7 NRMS of theta", "J7_theta", "%"),
        ("largest command", "max_volts", "V"), ("realizable (<= 3.8 V)", "realizable", ""),
        ("overruns", "overrun_pct", "%"), ("lateness p99", "lateness_p99_us", "us"),
        ("steps", "steps", ""), ("wall time", "wall_s", "s"),
    ]
    lines = []
    for label, key, unit in rows:
        v = metrics.get(key)
        if v is None:
            continue
        text = f"{v:.6g}" if isinstance(v, float) else str(v)
        lines.append(f"  {label:<28} {text:>12} {unit}")
    return "\n".join(lines)


def config_from_args(args, *sets: str):
    """--preset, then --config FILE.toml (whose own ``preset`` is used when
    --preset is not given), then --set, then ``sets`` from other flags."""
    overrides = load_config_file(args.config) if args.config else {}
    preset = args.preset or overrides.pop("preset", None)
    return build_config(preset, overrides, [*(args.set or []), *sets])


def cmd_run(args) -> int:
    from .run import Run

    try:
        cfg = config_from_args(args, *([f"mode={args.mode}"] if args.mode else []))
    except ConfigError as exc:
        _err(str(exc))
        return EXIT_CONFIG
    run = Run(cfg, out_dir=args.out, record=not args.no_record)
    bar = None
    if not args.quiet and sys.stderr.isatty():
        bar = threading.Thread(target=_progress_bar, args=(run, sys.stderr), daemon=True)
        bar.start()
    elif not args.quiet:
        print(f"run {run.id}: {cfg.preset or 'custom'}, {cfg.n_steps} steps at dt={cfg.dt} s, mode {cfg.mode}",
              file=sys.stderr)
    try:
        status = run.execute()
    except KeyboardInterrupt:
        run.stop("interrupted by the operator")
        status = run.status()
    except (ValueError, OSError) as exc:
        if run.state == "created":  # refused before anything moved
            _err(str(exc))
            return EXIT_CONFIG
        _err(f"run {run.id} failed: {exc}")
        return EXIT_FAILED
    if bar:
        bar.join(1.0)
    print(f"run {run.id}: {status['state']}" + (f" ({status['reason']})" if status["reason"] else ""))
    if status["recording"]:
        print(f"recording: {status['recording']}")
    print(format_metrics(status["metrics"]))
    if args.json:
        print(json.dumps({"run_id": run.id, "recording": status["recording"], "state": status["state"],
                          "reason": status["reason"], "metrics": status["metrics"]}))
    return _EXIT.get(status["state"], EXIT_FAILED)


def cmd_report(args) -> int:
    from .recording import RecordingError
    from .report import write_report

    try:
        paths = write_report(args.recording, args.out)
    except (RecordingError, FileNotFoundError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    for p in paths:
        print(p)
    return EXIT_OK


def cmd_recover(args) -> int:
    from .recording import RecordingError, recover, summary

    try:
        out = recover(args.recording, args.out)
        note = summary(out)["recovered_note"]
    except (RecordingError, ValueError, FileNotFoundError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    print(f"eadc recover: {note}", file=sys.stderr)   # what was kept, and what the damage lost
    print(out)
    return EXIT_OK


def cmd_export(args) -> int:
    from .recording import RecordingError
    from .recording.export import SUFFIXES, ExportError, export

    src = Path(args.recording)
    out = Path(args.out) if args.out else src.with_suffix(SUFFIXES[args.format])
    if out.resolve() == src.resolve():
        _err(f"--out {out} is the recording itself: name another file")
        return EXIT_CONFIG
    channels = [c for item in args.channels or [] for c in item.split(",") if c]
    try:
        export(src, out, args.format, channels or None, args.every, args.t_from, args.t_to)
    except ExportError as exc:
        _err(str(exc))
        return EXIT_CONFIG
    except (RecordingError, OSError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    print(out)
    if args.format == "csv":
        print(f"{out}.json")
    return EXIT_OK


def cmd_retention(args) -> int:
    from .recording.retention import apply, choose, scan

    if args.older_than_days is None and args.budget_mb is None:
        _err("retention: give --older-than-days N, --budget-mb MB or both")
        return EXIT_CONFIG
    folder = Path(args.folder)
    if not folder.is_dir():
        _err(f"{folder}: not a folder of recordings")
        return EXIT_CONFIG
    entries, busy = scan(folder)
    chosen = choose(entries, args.older_than_days, args.budget_mb, keep=frozenset(busy))
    for rec_id in busy:
        print(f"left alone: {rec_id} (no end record, changed in the last 10 minutes: a run may be writing it)",
              file=sys.stderr)
    action = "delete" if args.delete else "archive"
    freed = sum(e.size_bytes for e in chosen)
    if args.dry_run:
        for e in chosen:
            print(e.id)
        print(f"would {action} {len(chosen)} recordings, {freed / 1e6:,.1f} MB (--dry-run)", file=sys.stderr)
        return EXIT_OK
    try:
        done = apply(folder, chosen, action, Path(args.archive) if args.archive else folder / "archive")
    except (OSError, ValueError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    for rec_id in done:
        print(rec_id)
    where = "" if args.delete else f" into {args.archive or folder / 'archive'}"
    print(f"{'deleted' if args.delete else 'archived'} {len(done)} recordings{where}, {freed / 1e6:,.1f} MB",
          file=sys.stderr)
    return EXIT_OK


def cmd_rig_emulator(args) -> int:
    from .emulator import Emulator, Faults

    try:
        marths = None
        if args.marths:
            given = [name for name, v in (("--rig", args.rig), ("--preset", args.preset),
                                          ("--config", args.config), ("--set", args.set)) if v]
            if given:
                raise ConfigError(f"--marths serves the maRTHS plant at the benchmark's dt = 1/1024 s; "
                                  f"{', '.join(given)} would choose a one-actuator rig: leave them out")
            from .marths.serving import Spec
            if not 0 < args.specimen_scale <= 10:
                raise ConfigError(f"--specimen-scale {args.specimen_scale:g}: allowed 0 < S <= 10 (the load cells' "
                                  "reading over the frame model's force)")
            marths = Spec(draw=args.marths_draw, noise_seed=None if args.noise_seed < 0 else args.noise_seed,
                          clip=args.clip, specimen_scale=args.specimen_scale)
        elif args.marths_draw is not None or args.clip or args.specimen_scale != 1.0:
            raise ConfigError("--marths-draw, --clip and --specimen-scale are options of --marths (the maRTHS plant)")
        cfg = config_from_args(args, *([f"rig.kind={args.rig}"] if args.rig else []))
        faults = Faults(
            latency=args.latency_ms * 1e-3, jitter=args.jitter_ms * 1e-3, drop_after=args.drop_after,
            stall_after=args.stall_after, nan_after=args.nan_after, out_of_range_after=args.out_of_range_after,
            out_of_range_value=args.out_of_range_value, bad_handshake=args.bad_handshake, seed=args.seed,
            actuator=args.fault_actuator)
        emulator = Emulator(cfg, host=args.host, port=args.port, faults=faults, command_log=args.command_log,
                            poll=args.receive == "poll", marths=marths)
    except (ConfigError, ValueError) as exc:
        _err(str(exc))
        return EXIT_CONFIG
    except OSError as exc:
        _err(str(exc))
        return EXIT_FAILED
    try:
        emulator.serve_forever(max_sessions=args.max_sessions)
    except KeyboardInterrupt:
        emulator.close()
    return EXIT_OK


def cmd_rehearse(args) -> int:
    from .identify import IdentificationError
    from .recording import RecordingError
    from .rehearse import rehearse

    try:
        planned = config_from_args(args)
    except ConfigError as exc:
        _err(str(exc))
        return EXIT_CONFIG
    try:
        out = rehearse(args.recording, planned, out_dir=args.out)
    except (RecordingError, IdentificationError, FileNotFoundError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    except ValueError as exc:  # ConfigError included: the planned test cannot run on the identified rig
        _err(str(exc))
        return EXIT_CONFIG
    idf = out["identified"]
    fo = idf["first_order"]
    print(f"identified from {idf['recording']}: {idf['fit']['chosen']}, fit {idf['fit']['fit_pct']:.2f} % "
          f"(validation); tau = {fo['tau'] * 1e3:.2f} ms, k = {fo['k']:.4f}, noise {idf['noise_rms']:.3g} m, "
          f"y behind r {idf['delay_ms']:.2f} ms")
    print(f"  {idf['fit']['excitation']['why']}")
    print(f"rehearsal {out['run_id']}: {out['state']}" + (f" ({out['reason']})" if out["reason"] else ""))
    print(format_metrics(out["metrics"]))
    if args.json:
        print(json.dumps(out))
    return _EXIT.get(out["state"], EXIT_FAILED)


def cmd_campaign(args) -> int:
    from .campaign import load_spec, run_campaign
    from .campaign.runner import SchedulerError
    from .campaign.store import ResultsError
    from .identify import IdentificationError
    from .recording import RecordingError

    if args.workers is not None and args.workers < 1:
        _err(f"--workers {args.workers}: allowed a whole number >= 1 (worker processes of the local cluster)")
        return EXIT_CONFIG
    try:
        spec = load_spec(args.spec)
    except ConfigError as exc:   # a SpecError is one
        _err(str(exc))
        return EXIT_CONFIG
    out_dir = Path(args.out) if args.out else Path("campaigns") / Path(args.spec).stem
    bar = None

    def progress(done: int, failed: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, desc="campaign", unit="sample", file=sys.stderr, dynamic_ncols=True)
        bar.n = done
        bar.set_postfix(done=done, failed=failed, refresh=False)
        bar.refresh()

    try:
        summary = run_campaign(spec, out_dir, workers=args.workers, scheduler=args.scheduler, progress=progress)
    except ConfigError as exc:   # a SpecError is one
        _err(str(exc))
        return EXIT_CONFIG
    except (ResultsError, RecordingError, IdentificationError, SchedulerError) as exc:
        _err(str(exc))
        return EXIT_FAILED
    except KeyboardInterrupt:
        _err(f"campaign interrupted: the samples done so far are in {out_dir}; run it again to go on")
        return EXIT_STOPPED
    finally:
        if bar is not None:
            bar.close()
    print(f"campaign {args.spec}: {summary['samples']} samples, {summary['ran']} ran, {summary['reused']} "
          f"reused, {summary['failed']} did not complete, {summary['wall_s']:.1f} s")
    print(f"results: {summary['results']}")
    if args.json:
        print(json.dumps(summary))
    return EXIT_OK


def cmd_calibrate(args) -> int:
    from .marths.calibration import CalibrationError, from_recordings, write

    out = Path(args.out)
    try:
        fitted, dt, trials = from_recordings(args.trials)
    except CalibrationError as exc:
        _err(str(exc))
        return EXIT_CONFIG
    try:
        write(out, fitted, dt, trials)
    except OSError as exc:
        _err(f"--out {out}: cannot be written ({exc.strerror or exc})")
        return EXIT_FAILED
    print(f"eadc calibrate: the RLS-FIR's taps of both actuators from {len(trials)} trials at dt = {dt:g} s; "
          f"a run starts from them with compensator.kind=rls-fir compensator.calibration={out}", file=sys.stderr)
    print(out)
    return EXIT_OK


def cmd_campaign_report(args) -> int:
    from .campaign.report import write_campaign_report
    from .campaign.store import ResultsError

    try:
        paths = write_campaign_report(args.dir)
    except ResultsError as exc:
        _err(str(exc))
        return EXIT_FAILED
    for p in paths:
        print(p)
    return EXIT_OK


def build_parser(*extensions) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eadc", description="EKF-based adaptive compensation of actuator "
                                     "dynamics (EADC) for real-time hybrid simulation")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("presets", help="list the paper's scenarios")
    p.set_defaults(func=cmd_presets)

    p = sub.add_parser("run", help="run a test headless and record it")
    p.add_argument("--preset", choices=list(PRESETS), help="start from one of the paper's scenarios")
    p.add_argument("--config", metavar="FILE.toml", help="config file (any part of the run config)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one key, e.g. compensator.alpha=50")
    p.add_argument("--out", default="recordings", metavar="DIR", help="folder for <run-id>.mcap (default recordings)")
    p.add_argument("--no-record", action="store_true", help="do not write a recording")
    p.add_argument("--mode", choices=["fast", "realtime"], help="fast: as fast as possible; realtime: paced at dt")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="write PNG figures of a recorded run")
    p.add_argument("recording", metavar="RUN.mcap")
    p.add_argument("--out", metavar="DIR", help="folder for the figures (default: beside the recording)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("recover", help="rewrite a cut (killed run) or damaged recording into a complete one: "
                       "every readable chunk, around any damaged one")
    p.add_argument("recording", metavar="FILE.mcap")
    p.add_argument("--out", metavar="FILE.mcap", help="write here instead of replacing (replacing keeps the "
                   "original beside it as .cut, or .damaged)")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("export", help="export a recording to Parquet, CSV, MATLAB or HDF5",
                       description="Export a recording's steps as one table (a column per field, with its "
                       "unit), and its events, config, info and metrics where the format keeps them: Parquet "
                       "key-value metadata, a CSV sidecar <out>.json, MATLAB structs (v5 .mat), HDF5 "
                       "attributes. Read chunk by chunk: any length of run.")
    p.add_argument("recording", metavar="REC.mcap")
    p.add_argument("--format", required=True, choices=["parquet", "csv", "mat", "h5"])
    p.add_argument("--out", metavar="FILE", help="the file to write (default: beside the recording, its suffix)")
    p.add_argument("--channels", action="append", metavar="NAMES",
                   help="fields (d,y,tau_hat) or topics (/eadc/estimates) to export, comma-separated or "
                   "repeated; t always (default: every field recorded)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="keep steps 0, N, 2N, ... (default 1: all)")
    p.add_argument("--from", type=float, dest="t_from", metavar="T", help="first time kept, s from the start")
    p.add_argument("--to", type=float, dest="t_to", metavar="T", help="last time kept, s from the start")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("retention", help="archive or delete old recordings, or the oldest beyond a size budget",
                       description="Archive (move, with their notes, into --archive DIR, default DIR/archive) or "
                       "delete (--delete) the recordings of a folder started more than --older-than-days N "
                       "ago, and/or the oldest until the folder holds at most --budget-mb MB. A file without "
                       "its end record changed in the last 10 minutes is left alone: a run may be writing it "
                       "(a running server's own POST /api/recordings/retention knows which it writes).")
    p.add_argument("folder", metavar="DIR", help="the recordings folder")
    p.add_argument("--older-than-days", type=float, metavar="N", help="recordings started more than N days ago")
    p.add_argument("--budget-mb", type=float, metavar="MB", help="then the oldest, until the folder holds at most MB")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--archive", metavar="DIR", help="move them here (default DIR/archive)")
    what.add_argument("--delete", action="store_true", help="delete them (and their notes)")
    p.add_argument("--dry-run", action="store_true", help="list what would be done, do nothing")
    p.set_defaults(func=cmd_retention)

    p = sub.add_parser("rig-emulator", help="serve a simulated rig over OpenFresco's generic TCP protocol",
                       description="Serve a simulated rig of the engine as an OpenFresco generic TCP server "
                       "(the controller side of ECGenericTCP), for rig.kind = openfresco-tcp runs, with "
                       "faults injected on demand. Fault counts are commands (setTrialResponse) received "
                       "in a session. The rig's dt must be the run's.")
    p.add_argument("--port", type=int, required=True, help="TCP port to listen on (0: a free one, printed)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--rig", choices=["first-order", "servo-hydraulic", "benchmark"],
                   help="the simulated rig (rig.kind)")
    p.add_argument("--preset", choices=list(PRESETS), help="take the rig and dt of one of the paper's scenarios")
    p.add_argument("--config", metavar="FILE.toml", help="config file (its rig section and dt are used)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one key, e.g. rig.kp=400, dt=0.002")
    p.add_argument("--command-log", metavar="FILE.csv", help="append every message received (session,seq,code,value)")
    p.add_argument("--max-sessions", type=int, metavar="N", help="exit after N sessions (default: serve until killed)")
    p.add_argument("--receive", choices=["block", "poll"], default="block",
                   help="wait for each message asleep in poll(2) (default) or by polling the socket in a "
                   "loop (the lowest latency, a core busy for the whole session: for benchmarks)")
    g = p.add_argument_group("the maRTHS plant (two actuators; docs/marths.md)")
    g.add_argument("--marths", action="store_true",
                   help="serve the multi-axial benchmark's 2 x 2 plant: both actuators' commands and readings "
                   "as vectors, handshake [2,0,0,0,0, 2,0,0,2,0, data_size]; the faults below apply")
    g.add_argument("--marths-draw", type=int, metavar="SEED",
                   help="the plant's uncertain draw of this seed (default: the nominal plant)")
    g.add_argument("--noise-seed", type=int, default=123, metavar="SEED",
                   help="seed of the measurement noise (default 123, the benchmark's nominal trial; -1: no noise)")
    g.add_argument("--clip", action="store_true", help="saturate the commands at 3.8 V (the benchmark does not)")
    g.add_argument("--specimen-scale", type=float, default=1.0, metavar="S",
                   help="the load cells read S times the frame model's force: a specimen stiffer (S > 1) or softer "
                   "than the model, which a run feeding back measured forces sees (rig.feedback = measured; "
                   "default 1)")
    g = p.add_argument_group("faults")
    g.add_argument("--latency-ms", type=float, default=0.0, metavar="MS", help="delay every reply by this much")
    g.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS", help="and by up to this much more (uniform)")
    g.add_argument("--seed", type=int, default=0, help="seed of the jitter")
    g.add_argument("--drop-after", type=int, metavar="N", help="close the connection after N commands")
    g.add_argument("--stall-after", type=int, metavar="N", help="stop replying after N commands")
    g.add_argument("--nan-after", type=int, metavar="N", help="reply y = NaN after N commands")
    g.add_argument("--out-of-range-after", type=int, metavar="N", help="reply an out-of-range y after N commands")
    g.add_argument("--out-of-range-value", type=float, default=10.0, metavar="M",
                   help="the y of --out-of-range-after, m (default 10)")
    g.add_argument("--bad-handshake", choices=["close", "echo"],
                   help="close the connection after the handshake, or send the handshake back")
    g.add_argument("--fault-actuator", type=int, metavar="N",
                   help="--marths: the NaN and out-of-range readings are actuator N's only (1 or 2; default both)")
    p.set_defaults(func=cmd_rig_emulator)
    p = sub.add_parser("rehearse", help="run a planned test on the rig identified from an earlier recording",
                       description="Identify the rig of RECORDING.mcap (first-order tau and k, noise, delay, a "
                       "low-order model chosen by BIC within what the excitation supports, the specimen's "
                       "stiffness and damping) and run the planned test on it, headless and fast.")
    p.add_argument("recording", metavar="RECORDING.mcap", help="an earlier run on the rig the test is planned for")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--preset", choices=list(PRESETS), help="the planned test: one of the paper's scenarios")
    g.add_argument("--config", metavar="FILE.toml", help="the planned test: a config file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one key of the planned test")
    p.add_argument("--out", metavar="DIR", help="record the rehearsal into DIR (default: no file)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    p.set_defaults(func=cmd_rehearse)

    p = sub.add_parser("campaign", help="run a grid / random campaign of simulated runs on Dask",
                       description="Run every sample of a campaign spec (TOML: preset or config, repeats, "
                       "[set], [grid], [random], rehearse) as a headless fast run on a Dask cluster; one "
                       "Parquet row per sample in DIR/results.parquet. Resumable: samples already in DIR "
                       "are not run again.")
    p.add_argument("spec", metavar="SPEC.toml")
    p.add_argument("--out", metavar="DIR", help="campaign folder (default campaigns/<spec name>)")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: cores)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running Dask scheduler instead of a local cluster")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    p.set_defaults(func=cmd_campaign)

    p = sub.add_parser("calibrate", help="fit the RLS-FIR's offline calibration on maRTHS trials run without "
                       "compensation", description="RoDeAC's offline calibration (Offline_calibration.m) of both "
                       "actuators' RLS-FIR from recordings of maRTHS trials run with compensator.kind = none, on "
                       "a controller or the simulated plant (a campaign's runs/ folder: "
                       "docs/campaigns/rls-fir-calibration.toml). A run starts from it with "
                       "compensator.kind=rls-fir compensator.calibration=FILE.json.")
    p.add_argument("trials", nargs="+", metavar="TRIAL", help="a trial's recording (.mcap), or a folder of them")
    p.add_argument("--out", required=True, metavar="FILE.json", help="the calibration file to write")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("campaign-report", help="figures and a Markdown summary of a campaign folder")
    p.add_argument("dir", metavar="DIR", help="the campaign folder (holding results.parquet)")
    p.set_defaults(func=cmd_campaign_report)
    for extend in extensions:
        extend(sub)
    return parser


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    parser = parser or build_parser()
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
