"""``open(path)``: a recording for analysis in Python (a notebook, a
script): its signals as a pandas DataFrame, or numpy arrays where pandas is
not installed, with their units; its events, config, info and metrics;
all at once, or chunk by chunk for a file larger than memory.

    rec = engine.recording.open("recordings/<run-id>.mcap")
    rec.metrics["nrms_pct"], rec.config["rig"]["kind"], rec.units["d"]
    df = rec.signals(["t", "d", "y", "tau_hat"], every=10)     # DataFrame; df.attrs["units"]
    for part in rec.chunks(["t", "y"]):                          # one chunk's steps at a time
        ...

Opening reads the summary only (no step is decoded); ``events`` decodes
the file once, keeping no step.  docs/recording.md has a worked example.
"""
from __future__ import annotations

import queue
import threading
import warnings
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .export import check as _check_range
from .export import kept, pick_fields
from .layout import UNITS, RecordingWarning
from .reader import load, summary

_QUEUED = 4      # chunks decoded ahead of the one the caller is at


def _pandas():
    try:
        import pandas
    except ImportError:
        return None
    return pandas


class RecordingFile:
    """A recording opened by :func:`open`.

    Attributes
    ----------
    path, run_id, preset, start_time, state, reason, complete, n_steps
        As ``engine.recording.summary`` reads them.
    config, info, metrics : dict
        The run's configuration, its descriptions and its end metrics
        (``delay_ms`` J1, ``nrms_pct`` J2, ``peak_pct`` J3, ``tau_hat``...).
    fields : list of str
        The signals recorded, ``t`` first (``engine.telemetry.FIELDS`` names).
    units : dict
        The unit of each field (SI; ``"1"`` for a number without one).
    """

    def __init__(self, path):
        self.path = Path(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RecordingWarning)
            s = summary(self.path)
        self.run_id, self.preset, self.start_time = s["run_id"], s["preset"], s["start_time"]
        self.state, self.reason, self.complete = s["state"], s["reason"], s["complete"]
        self.n_steps, self.config, self.info, self.metrics = s["n_steps"], s["config"], s["info"], s["metrics"]
        self.fields = pick_fields(s["fields"], None)
        self.units = {f: UNITS.get(f, "") for f in self.fields}
        self._events: list[dict] | None = None

    def __repr__(self) -> str:
        return (f"<recording {self.run_id}: {self.preset or 'custom'}, {self.state}, {self.n_steps:,} steps, "
                f"{len(self.fields)} fields>")

    @property
    def events(self) -> list[dict]:
        """Every event (``t``, ``kind``, ``message``, ``values``, ``severity``),
        decoded once (the steps are skipped, one chunk's memory)."""
        if self._events is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RecordingWarning)
                self._events = load(self.path, steps=lambda first, columns: None).events
        return self._events

    def signals(self, fields: list[str] | None = None, every: int = 1, t_from: float | None = None,
                t_to: float | None = None, frame: str | None = None) -> Any:
        """The steps kept (every ``every``-th of the run, ``t_from <= t <=
        t_to``) of ``fields`` (names or topics; default all), in memory at
        once: a DataFrame (``frame="pandas"``, the default where pandas is
        installed; units in ``df.attrs["units"]``) or a dict of float64
        arrays (``frame="numpy"``)."""
        parts = list(self.chunks(fields, every, t_from, t_to, frame="numpy"))
        names = pick_fields(self.fields, fields)
        columns = {f: (np.concatenate([p[f] for p in parts]) if parts else np.empty(0)) for f in names}
        return self._frame(columns, frame)

    def chunks(self, fields: list[str] | None = None, every: int = 1, t_from: float | None = None,
               t_to: float | None = None, frame: str | None = None) -> Iterator[Any]:
        """The same, one chunk of the file at a time (a few thousand steps):
        the memory taken is a few chunks', whatever the length of the run.
        Chunks with no step kept are skipped."""
        _check_range("parquet", every, t_from, t_to)
        names = pick_fields(self.fields, fields)
        out: queue.Queue = queue.Queue(_QUEUED)
        stop = threading.Event()

        def steps(first: int, columns: dict) -> None:
            if stop.is_set():
                raise _Stopped()
            keep = kept(first, columns["t"], every, t_from, t_to)
            if keep.any():
                out.put({f: np.array(columns[f][keep]) for f in names})   # columns live only during the call

        def work():
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RecordingWarning)
                    load(self.path, steps=steps)
                out.put(None)
            except BaseException as exc:      # handed to the caller's thread
                out.put(exc)

        thread = threading.Thread(target=work, name="eadc-recording-chunks", daemon=True)
        thread.start()
        try:
            while (item := out.get()) is not None:
                if isinstance(item, _Stopped):
                    return
                if isinstance(item, BaseException):
                    raise item
                yield self._frame(item, frame)
        finally:
            stop.set()
            while thread.is_alive():          # let a reader blocked on a full queue finish
                try:
                    out.get(timeout=0.05)
                except queue.Empty:
                    pass

    def _frame(self, columns: dict[str, np.ndarray], frame: str | None) -> Any:
        if frame not in (None, "pandas", "numpy"):
            raise ValueError(f"frame={frame!r}: allowed 'pandas', 'numpy' or None (pandas where installed)")
        pd = _pandas() if frame != "numpy" else None
        if pd is None:
            if frame == "pandas":
                raise ImportError("frame='pandas' needs pandas: pip install pandas (or use frame='numpy')")
            return columns
        df = pd.DataFrame(columns)
        df.attrs["units"] = {f: self.units[f] for f in columns}
        return df


class _Stopped(Exception):
    """The caller stopped iterating: the reader thread ends."""


def open(path) -> RecordingFile:  # noqa: A001 - engine.recording.open, as the analysis docs name it
    """Open a recording for analysis (see the module docstring)."""
    return RecordingFile(path)
