"""Recovering a cut or damaged recording (a killed process, a full disk, a
chunk that fails its CRC): every readable chunk of it rewritten as a
complete file (``recover``, ``eadc recover``)."""
from __future__ import annotations

import math
import os
import shutil
import warnings
from pathlib import Path

import numpy as np

from engine.telemetry import COL, N_FIELDS, N_FIELDS_WIDE

from .layout import RECOVERED_REASON, RecordingError, RecordingWarning
from .reader import Recording, load
from .writer import RecordingWriter


def recover(path, out=None) -> Path:
    """Rewrite a cut or damaged recording as a complete one.

    Every recovered step and event is kept; the end record says state
    ``"incomplete"``, reason ``"recovered from a cut file"`` (a file cut after
    its end record keeps the state it had).  A damaged file is salvaged
    around the damage: the readable chunks before and after each damaged
    stretch, their steps' ``t`` showing the gap; it keeps the state its end
    record had, and its ``recovered_note`` names the lost steps.  By default
    the file is replaced atomically and the original kept beside it as
    ``<name>.cut`` (``<name>.damaged`` for a damaged one); with ``out`` the
    result goes there and the original is left alone.

    Raises
    ------
    RecordingError
        The file is complete already (nothing to recover), unreadable, or
        damaged before its first readable step (nothing to salvage).
    RecordingWriteError
        The rewritten file could not be written (the original is untouched).
    """
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        rec = load(path)
    if rec.complete:
        raise RecordingError(f"{path}: the recording is complete; recover only rewrites cut "
                             "files and leaves complete ones alone")
    if rec.damage and rec.n_steps == 0:
        raise RecordingError(f"{path}: no step can be read ({rec.recovered_note}); nothing to salvage")
    in_place = out is None or Path(out).resolve() == path.resolve()
    target = path if in_place else Path(out)
    keep = path.with_name(path.name + (".damaged" if rec.damage else ".cut"))
    if not in_place and target.exists():
        raise RecordingError(f"{target}: exists already; recover does not overwrite it")
    if in_place and keep.exists():
        raise RecordingError(f"{path}: {keep.name} exists already (an earlier recovery?); move "
                             "it away first")
    tmp = target.with_name(f".{target.name}.recovering-{os.getpid()}")
    try:
        _rewrite(rec, tmp, original=path.name)
        if in_place:
            try:
                os.link(path, keep)
            except OSError:
                shutil.copy2(path, keep)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def _rewrite(rec: Recording, tmp: Path, original: str) -> None:
    w = RecordingWriter(tmp, run_id=rec.run_id, config=rec.config, info=rec.info,
                        substructure=rec.substructure, timing=rec.timing, start_ns=rec.start_ns,
                        compensator=rec.compensator, opensees=rec.opensees, actuators=rec.actuators,
                        chunk_seconds=math.inf)
    try:
        rows = np.zeros((rec.n_steps, N_FIELDS if rec.actuators == 1 else N_FIELDS_WIDE))
        for name, values in rec.signals.items():
            rows[:, COL[name]] = values
        t = rows[:, COL["t"]]
        done = 0
        for ev in rec.events:
            upto = max(done, int(np.searchsorted(t, ev["t"], side="right")))
            w.write_block(rows[done:upto])
            done = upto
            w.write_event(ev["t"], ev["kind"], ev["message"], ev.get("values"), ev.get("severity"))
        w.write_block(rows[done:])
        cut_after_end = rec.state != "incomplete"
        end = "its end record was intact" if cut_after_end else "the run has no end record"
        if rec.damage:
            note = (f"salvaged {rec.n_steps} steps and {len(rec.events)} events from the readable chunks of "
                    f"the damaged file {original} ({_lost(rec)}); {end}")
        else:
            note = (f"recovered {rec.n_steps} steps and {len(rec.events)} events from the complete "
                    f"chunks of the cut file {original}; {end}")
        w.close(rec.state if cut_after_end else "incomplete",
                rec.reason if cut_after_end else RECOVERED_REASON, rec.metrics, recovered_note=note)
    except BaseException:
        w.close("failed")  # releases the file (after a write error it raises nothing)
        raise


def _lost(rec: Recording) -> str:
    """'steps 43236-57648 lost' for the damaged stretches of ``rec``."""
    spans = []
    for d in rec.damage:
        first, resumed = d["first_step"], d["resumed_at"]
        if resumed is None:
            spans.append(f"{first}-")
        elif resumed > first:
            spans.append(f"{first}-{resumed - 1}")
    return f"steps {', '.join(spans)} lost" if spans else "no step lost"
