"""The RLS-FIR's offline calibration as a lab makes it: trials run without
compensation, on its controller or the simulated plant, recorded; read
back here into the calibration a run of ``compensator.kind = rls-fir``
starts from (``compensator.calibration``), as RoDeAC's
``Offline_calibration.m`` makes it from its trials (``rls_fir.calibrate``).

    eadc campaign docs/campaigns/rls-fir-calibration.toml --out cal   # the benchmark's six trials, simulated
    eadc calibrate cal/runs --out rls-fir.json
    eadc run --preset marths-elcentro --set compensator.kind=rls-fir \\
             --set compensator.calibration=rls-fir.json

A recording's row k holds the targets d_k, d_2,k and the strokes y_k,
y_2,k (``Benchmark._publish``), as column k of a trial's arrays: the
pairs ``rls_fir.calibrate`` fits, from row 1 on (row 0 is the rest before
the first target).

The file is JSON, so a lab can read and keep it beside its test log: the
format's name, the control period it was fitted at, the taps theta0 (2 x
4) and the inverse correlation matrices P0 (2 x 4 x 4) per actuator, and
the recordings it came from.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .rls_fir import TAPS, Calibration, calibrate

KEY = "compensator.calibration"
FORMAT = "eadc-lab rls-fir calibration"
VERSION = 1
MAX_BYTES = 64 * 1024


class CalibrationError(ValueError):
    """A recording cannot be a calibration trial, or a calibration file is
    not one; the message says which and how to fix it."""


class RecordedTrial(NamedTuple):
    """A recorded trial as ``rls_fir.calibrate`` takes one: the targets and
    the measured strokes (2, n), row k of the recording in column k."""

    xa_t: np.ndarray
    xa_m: np.ndarray


def trial_files(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """The recordings named: files as given, folders by their ``*.mcap``
    (a campaign's ``runs/``), in name order."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise CalibrationError(f"{p} holds no recording (*.mcap): name the trials' files or their folder "
                                       "(a campaign's runs/, kept with keep_files = true)")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise CalibrationError(f"{p}: no such file or folder")
    return out


def from_recordings(paths: Sequence[str | os.PathLike]) -> tuple[Calibration, float, list[str]]:
    """(calibration, dt, the recordings' paths) from trials without
    compensation: ``rls_fir.calibrate`` on their targets and strokes."""
    from ..recording import RecordingError, load

    files = trial_files(paths)
    if not files:
        raise CalibrationError("calibrating needs at least one recording of a trial run with compensator.kind = none")
    trials, dts = [], []
    for path in files:
        try:
            rec = load(path)
        except (RecordingError, OSError) as exc:
            raise CalibrationError(f"{path}: cannot be read as a recording: {exc}") from exc
        cfg = rec.config
        rig, compensator = cfg.get("rig", {}).get("kind"), cfg.get("compensator", {}).get("kind")
        if rig != "marths" or rec.actuators != 2:
            raise CalibrationError(f"{path} is not a run of the maRTHS rig (rig.kind = {rig}): the RLS-FIR is "
                                   "calibrated on the two actuators' trials")
        if compensator != "none":
            raise CalibrationError(f"{path} was run with compensator.kind = {compensator}: a calibration trial "
                                   "is run without compensation (compensator.kind = none), so its commands are "
                                   "its targets")
        if rec.state != "completed" or not rec.complete or rec.damage:
            raise CalibrationError(f"{path} is a trial that did not complete (state {rec.state}"
                                   f"{', damaged' if rec.damage else ''}): run it again, or leave it out")
        s = rec.signals
        if s["d"].size < TAPS + 2:
            raise CalibrationError(f"{path} has {s['d'].size} steps: a trial needs more than {TAPS + 1}")
        target, measured = np.stack((s["d"], s["d_2"])), np.stack((s["y"], s["y_2"]))
        if not (np.all(np.isfinite(target)) and np.all(np.isfinite(measured))):
            raise CalibrationError(f"{path} holds a non-finite target or stroke: it cannot be fitted")
        trials.append(RecordedTrial(target, measured))
        dts.append(float(cfg["dt"]))
    if any(not math.isclose(dt, dts[0], rel_tol=1e-12) for dt in dts):
        raise CalibrationError(f"the trials were run at different control periods dt ({sorted(set(dts))} s): "
                               "the taps are fitted at one; calibrate each dt on its own")
    return calibrate(trials), dts[0], [str(f) for f in files]


def write(path: str | os.PathLike, calibration: Calibration, dt: float, trials: Sequence[str] = ()) -> Path:
    """The calibration as its JSON file, written whole or not at all."""
    path = Path(path)
    body = {"format": FORMAT, "version": VERSION, "dt": dt, "taps": TAPS,
            "theta0": calibration.theta0.tolist(), "P0": calibration.P0.tolist(), "trials": list(trials)}
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(json.dumps(body, indent=1) + "\n")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read(name: str | os.PathLike, dt: float, data_dirs: Sequence[str | os.PathLike] | None = None) -> Calibration:
    """``compensator.calibration``'s file for a run at ``dt``: read as
    ``engine.files.read_user_file`` reads a user's file (under a server's
    ``data_dirs`` only), checked whole; ``ConfigError`` naming the key."""
    from ..config import ConfigError
    from ..files import FileRefused, read_user_file

    try:
        data, _ = read_user_file(name, key=KEY, data_dirs=data_dirs, max_bytes=MAX_BYTES)
    except FileRefused as exc:
        raise ConfigError(f"{KEY} = {os.fspath(name)}: {exc.reason}", key=KEY, value=os.fspath(name)) from None
    try:
        return parse(data, dt)
    except CalibrationError as exc:
        raise ConfigError(f"{KEY} = {os.fspath(name)} is not a usable RLS-FIR calibration: {exc} (make one with "
                          "`eadc calibrate TRIALS --out FILE.json`, docs/marths.md)", key=KEY,
                          value=os.fspath(name)) from None


def parse(data: bytes, dt: float) -> Calibration:
    """A calibration file's content, checked for a run at ``dt``
    (``CalibrationError`` saying what is wrong)."""
    refuse = CalibrationError
    try:
        body = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise refuse("it is not UTF-8 text") from None
    except json.JSONDecodeError as exc:   # its position only: never the file's text
        raise refuse(f"it is not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise refuse(f'its "format" is not "{FORMAT}"')
    if body.get("version") != VERSION:
        raise refuse(f"version {body.get('version')!r}; this eadc reads version {VERSION}")
    try:
        theta0 = np.asarray(body["theta0"], dtype=float)
        P0 = np.asarray(body["P0"], dtype=float)
        fitted_dt = float(body["dt"])
    except (KeyError, TypeError, ValueError) as exc:
        raise refuse(f"theta0, P0 and dt must be numbers ({exc!r})") from None
    if theta0.shape != (2, TAPS) or P0.shape != (2, TAPS, TAPS):
        raise refuse(f"theta0 is {theta0.shape} and P0 {P0.shape}; they must be (2, {TAPS}) and "
                     f"(2, {TAPS}, {TAPS}), one row per actuator")
    if not (np.all(np.isfinite(theta0)) and np.all(np.isfinite(P0))):
        raise refuse("it holds a non-finite number")
    for i in range(2):   # an inverse correlation matrix: symmetric, positive definite, or the RLS diverges
        if not np.allclose(P0[i], P0[i].T, rtol=1e-9, atol=0) or np.linalg.eigvalsh(P0[i]).min() <= 0:
            raise refuse(f"actuator {i + 1}'s P0 is not symmetric positive definite")
    if not math.isclose(fitted_dt, dt, rel_tol=1e-9):
        raise refuse(f"it was fitted at dt = {fitted_dt:g} s and this run's dt is {dt:g} s; the taps hold "
                     "at the period they were fitted at")
    return Calibration(theta0=theta0, P0=P0)
