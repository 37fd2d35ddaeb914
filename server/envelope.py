"""A recording decimated for a plot: per bucket of steps, the minimum and
the maximum of each signal, so a peak between two plotted points is never
lost, and never more values per signal than asked for.

The compare view of the dashboard overlays recordings of any length with
it: a 10 s case1 run (100,000 steps) and a 3 s sim3 run (3,000) alike come
as at most ``points`` values per signal.  The file is read chunk by chunk
(``engine.recording.load(path, steps=...)``), so the memory taken is the
buckets' and one chunk's, however long the run was.
"""
from __future__ import annotations

import math

import numpy as np

from engine.recording import load, summary
from engine.rigs import reports_force

from .tap import json_list

# served signals: telemetry columns, and y - d (the tracking error)
SIGNALS = ("tau_hat", "k_hat", "tau_true", "k_true", "d", "r", "y", "error", "F")
# a recording of two actuators (rig.kind = marths) also has actuator 2's, and the DOFs'
# with their synchronisation errors imposed minus asked (as the live tap's SYNC)
SIGNALS_2 = ("tau_hat_2", "k_hat_2", "d_2", "r_2", "y_2", "error_2", "F_2",
             "X_target", "theta_target", "X", "theta", "X_error", "theta_error")
# derived signals: name -> (minuend, subtrahend), each a column of the file
_DIFFERENCES = {"error": ("y", "d"), "error_2": ("y_2", "d_2"),
                "X_error": ("X", "X_target"), "theta_error": ("theta", "theta_target")}


def envelope(path, points: int) -> dict:
    """The recording at ``path`` in ``points // 2`` buckets (or fewer: one
    per step at most).

    Returns ``points``, ``every`` (steps a bucket), ``n_steps``, ``dt``,
    ``t`` (first time of each bucket, s), ``signals`` (name -> ``{"min":
    [...], "max": [...]}``, None where a bucket holds no finite value:
    the safe state's d, and every bucket of steps a damaged file lost), the
    run's ``metrics`` and a ``warning`` (None for an intact file; for a cut
    or damaged one what was read and what is lost).  A signal with no finite
    value at all (the true values on a real rig) and F on a rig that
    reports no force are left out; ``SIGNALS_2`` are only in a recording of
    two actuators."""
    if points < 2:
        raise ValueError(f"points = {points}: at least 2 (a minimum and a maximum)")
    # the bucket width needs the length first: the summary has it without decoding
    n = summary(path, verify=False)["n_steps"]   # the load below finds any damage
    every = max(1, math.ceil(n / (points // 2)))
    buckets = math.ceil(n / every)
    lo = {name: np.full(buckets, np.nan) for name in SIGNALS + SIGNALS_2}
    hi = {name: np.full(buckets, np.nan) for name in SIGNALS + SIGNALS_2}
    t = np.full(buckets, np.nan)
    seen: set[str] = set()
    end = 0      # one past the last step read

    def take(first: int, columns: dict) -> None:
        nonlocal end
        m = min(len(columns["t"]), buckets * every - first)   # never past the summary's length
        if m <= 0:
            return
        end = max(end, first + m)
        k = np.arange(first, first + m)
        b = k // every
        starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        ub = b[starts]
        cols = {name: x[:m] for name, x in columns.items()}
        for name, (a, b) in _DIFFERENCES.items():
            if a in cols and b in cols:
                cols[name] = cols[a] - cols[b]
        for name in SIGNALS + SIGNALS_2:
            x = cols.get(name)
            if x is None:
                continue
            seen.add(name)
            # a bucket can span two chunks: fold this chunk's part into it
            lo[name][ub] = np.fmin(lo[name][ub], np.fmin.reduceat(x, starts))
            hi[name][ub] = np.fmax(hi[name][ub], np.fmax.reduceat(x, starts))
        heads = k % every == 0
        t[k[heads] // every] = cols["t"][heads]

    rec = load(path, steps=take)
    n_read = min(rec.n_steps, n)                 # a cut or damaged file: what could be read
    used = math.ceil(end / every)
    dt = rec.config.get("dt")
    lost = np.flatnonzero(~np.isfinite(t[:used]))
    if len(lost):   # buckets of steps a damaged chunk lost: their time from the step index, no values
        known = np.flatnonzero(np.isfinite(t[:used]))
        t0 = t[known[0]] - known[0] * every * (dt or 0.0) if len(known) else 0.0
        t[lost] = t0 + lost * every * (dt or 0.0)
    if not reports_force(rec.config.get("rig") or {}):
        seen.difference_update(("F", "F_2"))
    out = {}
    for name in SIGNALS + SIGNALS_2:
        if name in seen and np.isfinite(hi[name][:used]).any():
            out[name] = {"min": json_list(lo[name][:used]), "max": json_list(hi[name][:used])}
    return {"points": points, "every": every, "n_steps": n_read, "dt": dt,
            "t": t[:used].tolist(), "signals": out, "metrics": rec.metrics,
            "warning": None if rec.complete else rec.recovered_note}
