"""A Rerun stream of a run, opened, fed and freed under one lock: the
plumbing ``server.rerun_live`` (a live run) and ``server.replay`` (a
recording) share.

``open_stream`` connects a new recording to a viewer (or an .rrd file) with
the run's blueprint (``server.rerun_blueprint``) and the entities' styles;
``send`` logs a batch of rows as columns; ``close_stream`` flushes and
disconnects, and ``free_orphans`` frees the streams nobody references (the
SDK keeps them otherwise, see ``close_stream``).
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import rerun as rr
from rerun_bindings import flush_and_cleanup_orphaned_recordings

from .replay_cli import DEFAULT_GRPC_URL
from .rerun_blueprint import (ACTUATOR_2_SERIES, APP_ID, DOF_SERIES, ERROR_SERIES, FORCE_XY, MM, OPENSEES_SERIES,
                              SERIES, TIMELINE, TRUE_SERIES, XY, blueprint, shows_true)

__all__ = ["close_stream", "free_orphans", "open_stream", "send"]

# rerun-sdk 0.41 takes its list of streams while holding the GIL when it
# creates one (new_recording, new_blueprint), and holds that list, without the
# GIL, while flush_and_cleanup_orphaned_recordings waits for every stream to
# flush -- whose last step, dropping an Arrow buffer over numpy data, needs the
# GIL: a stream created while another is cleaned up deadlocks the process
# (seen with 6 threads opening and closing streams).  Both go under this lock,
# which a thread waits for without holding the GIL.
_SDK = threading.Lock()


def open_stream(recording_id: str, name: str, simulated: bool, force: bool, grpc_url: str | None,
          save_path: str | Path | None, window_s: float | None, *, opensees: bool = False,
          actuators: int = 1) -> rr.RecordingStream:
    with _SDK:
        stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
        view = blueprint(simulated, window_s, force, opensees, actuators)
        if save_path is not None:
            stream.save(save_path)
            stream.send_blueprint(view, make_active=True, make_default=True)
        else:
            url = grpc_url or DEFAULT_GRPC_URL
            stream.connect_grpc(url)
            # not stream.send_blueprint: in rerun-sdk 0.41 it builds the blueprint in
            # an in-memory stream that references itself and is never freed (two
            # threads for the life of the process, every run); a blueprint sent on
            # its own gRPC stream is released as soon as it is sent
            view.connect_grpc(APP_ID, url=url, make_active=True, make_default=True)
    stream.send_recording_name(name)
    for entity, (_col, _scale, label, colour) in _series(simulated, actuators).items():
        stream.log(entity, rr.SeriesLines(names=label, colors=[colour]), static=True)
    stream.log(ERROR_SERIES[0], rr.SeriesLines(names=ERROR_SERIES[1], colors=[ERROR_SERIES[2]]), static=True)
    if opensees:
        entity, _col, _scale, label, colour = OPENSEES_SERIES
        stream.log(entity, rr.SeriesLines(names=label, colors=[colour]), static=True)
    for entity, (*_axes, colour) in _xy(force).items():
        # the 2D view draws y downwards: flip the points' frame so y is up
        stream.log(entity, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        stream.log(entity, rr.Points2D.from_fields(colors=[colour], radii=rr.Radius.ui_points(1.5)),
                   static=True)
    return stream


def free_orphans() -> None:
    """Free the streams nobody references any more (see ``close_stream``)."""
    with _SDK:
        flush_and_cleanup_orphaned_recordings()


def close_stream(stream: rr.RecordingStream, timeout: float) -> None:
    """Flush (at most ``timeout`` s) and disconnect a stream.

    That alone does not free it: in rerun-sdk 0.41 a ``RecordingStream``
    whose last reference is dropped is only disconnected and kept, with its
    RecordingStream and ChunkBatcher threads, in a list of orphans until
    ``flush_and_cleanup_orphaned_recordings`` (which ``rr.init`` also
    calls) frees the orphans nobody references.  So the caller drops its
    last reference after this, then calls ``free_orphans`` (see
    ``server.rerun_live.LiveLogger._run``)."""
    try:
        stream.flush(timeout_sec=timeout)
    finally:
        stream.disconnect()


XY_ROW_S = 0.1   # s of the run in one row of an XY diagram


def _xy(force: bool) -> dict:
    return {e: v for e, v in XY.items() if force or e not in FORCE_XY}


def _series(simulated: bool, actuators: int) -> dict:
    """The series a run's view has (``server.rerun_blueprint``)."""
    true = shows_true(simulated, actuators)
    out = {e: v for e, v in SERIES.items() if true or e not in TRUE_SERIES}
    if actuators > 1:
        out.update(ACTUATOR_2_SERIES)
        out.update(DOF_SERIES)
    return out


def send(stream: rr.RecordingStream, col, simulated: bool, force: bool, opensees: bool = False,
         actuators: int = 1) -> None:
    """One batch of rows as columns, in the units of ``SERIES``;
    ``col(name)`` gives the array of a signal of ``_NAMES`` (SI)."""
    index = [rr.TimeColumn(TIMELINE, duration=col("t"))]
    for entity, (name, scale, _label, _colour) in _series(simulated, actuators).items():
        stream.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=col(name) * scale))
    stream.send_columns(ERROR_SERIES[0], indexes=index,
                        columns=rr.Scalars.columns(scalars=(col("y") - col("d")) * MM))
    if opensees:
        entity, name, scale, _label, _colour = OPENSEES_SERIES
        stream.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=col(name) * scale))
    # the XY diagrams: a row per XY_ROW_S of the run (at its last time) holding its
    # points, not a row a point: the viewer gathers a view's rows over its window
    # every frame, and 100 rows of 50 points cost it a fraction of 5000 rows of one
    t = col("t")
    starts = np.r_[0, np.flatnonzero(np.diff(np.floor(t / XY_ROW_S))) + 1]
    lengths = np.diff(np.r_[starts, len(t)])
    rows = [rr.TimeColumn(TIMELINE, duration=t[starts + lengths - 1])]
    for entity, (x, sx, y, sy, _colour) in _xy(force).items():
        xy = np.column_stack((col(x) * sx, col(y) * sy))
        stream.send_columns(entity, indexes=rows, columns=rr.Points2D.columns(positions=xy).partition(lengths))
