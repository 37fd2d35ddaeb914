"""A recording decimated for a plot: per bucket of steps, the minimum and
the maximum of each signal, so a peak between two plotted points is never
lost, and never more values per signal than asked for.

The compare view of the dashboard overlays recordings of any length with
it: a 10 s case1 run (100,000 steps) and a 3 s sim3 run (3,000) alike come
as at most ``points`` values per signal.
"""
from __future__ import annotations

import math

import numpy as np

from engine.recording import Recording

from .rerun_log import reports_force

# served signals: telemetry columns, and y - d (the tracking error)
SIGNALS = ("tau_hat", "k_hat", "tau_true", "k_true", "d", "r", "y", "error", "F")


def envelope(rec: Recording, points: int) -> dict:
    """``rec`` in ``points // 2`` buckets (or fewer: one per step at most).

    Returns ``points``, ``every`` (steps a bucket), ``n_steps``, ``dt``,
    ``t`` (first time of each bucket, s), ``signals`` (name -> ``{"min":
    [...], "max": [...]}``, None where a bucket holds no finite value:
    the safe state's d) and the run's ``metrics``.  A signal with no finite
    value at all (the true values on a real rig) and F on a rig that
    reports no force are left out."""
    if points < 2:
        raise ValueError(f"points = {points}: at least 2 (a minimum and a maximum)")
    n = rec.n_steps
    every = max(1, math.ceil(n / (points // 2)))
    buckets = math.ceil(n / every)
    columns = dict(rec.signals)
    if "y" in columns and "d" in columns:
        columns["error"] = columns["y"] - columns["d"]
    if not reports_force(rec.config.get("rig") or {}):
        columns.pop("F", None)
    out = {}
    for name in SIGNALS:
        x = columns.get(name)
        if x is None or not np.isfinite(x).any():
            continue
        padded = np.full(buckets * every, np.nan)
        padded[:n] = x
        grid = padded.reshape(buckets, every)
        out[name] = {"min": _json(np.fmin.reduce(grid, axis=1)), "max": _json(np.fmax.reduce(grid, axis=1))}
    t = np.asarray(rec.signals.get("t", np.zeros(0)))[::every]
    return {"points": points, "every": every, "n_steps": n, "dt": rec.config.get("dt"),
            "t": t.tolist(), "signals": out, "metrics": rec.metrics}


def _json(values: np.ndarray) -> list:
    return [v if math.isfinite(v) else None for v in values.tolist()]
