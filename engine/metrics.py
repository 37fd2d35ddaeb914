"""Metrics of a run: tracking quality and convergence of the estimates.

Pure functions over arrays (scipy.signal style).  All tracking figures are
taken from ``start`` on, so the estimator's transient does not count.
"""
from __future__ import annotations

import numpy as np

from .jsonable import jsonable

# Every metric a run can report (``compute`` below, plus what
# ``engine.run.Run`` adds: the safe-state split, wall time, realtime
# lateness, the network rig's round trip).  Campaign results (Parquet) have
# one column per name, so their schema stays fixed whatever a run produced;
# a metric missing from a run is a null.  Add a new metric's name here.
METRIC_NAMES = (
    "steps", "simulated_s", "delay_ms", "nrms_pct", "peak_pct",
    "tau_hat", "tau_hat_settle_s", "k_hat", "k_hat_settle_s", "tau_true", "k_true",
    "pga", "peak_base_acceleration", "peak_isolator_displacement",
    "test_steps", "safe_state_steps", "wall_s",
    "overruns", "overrun_pct", "lateness_p50_us", "lateness_p99_us", "lateness_max_us",
    "stretched_s", "stretched_pct", "min_step_gap_us",
    "rtt_p50_us", "rtt_p99_us", "rtt_max_us",
    "stability_margin",
) + (
    # a run with two actuators (rig.kind = marths, engine.marths.run): the benchmark's criteria, per
    # actuator (_1, _2), per DOF (_X, _theta) or per upper storey (_x2 ... _theta3); null for one actuator
    "J1_1", "J1_2", "J2_1", "J2_2", "J3_1", "J3_2", "J4_1", "J4_2",
    "J5_X", "J5_theta", "J6_X", "J6_theta", "J7_X", "J7_theta", "J9_X", "J9_theta",
    "J8_x2", "J8_theta2", "J8_x3", "J8_theta3", "J10_x2", "J10_theta2", "J10_x3", "J10_theta3",
    "sync", "dof_delay_X", "dof_delay_theta", "max_volts", "realizable",
)
# the metrics among them that are counts (integers); the others are floats
COUNT_METRICS = frozenset({"steps", "test_steps", "safe_state_steps", "overruns"})


def delay(d: np.ndarray, y: np.ndarray, dt: float, max_lag: float = 0.2) -> float:
    """Delay of y behind d by cross-correlation, s (positive: y lags).

    c(L) = sum_i w_i d_i y_{i+L} over a fixed middle window of d (so every lag
    |L| <= max_lag / dt sums the same number of terms), with a Hann taper w so
    that the window's edges do not pull the peak; the integer peak is refined
    to a fraction of a sample by a parabola through it and its neighbours."""
    d = np.asarray(d, float) - np.mean(d)
    y = np.asarray(y, float) - np.mean(y)
    n = len(d)
    m = int(min(max_lag / dt, n // 4))
    if m < 1 or not np.any(d) or not np.any(y):
        return float("nan")
    core = d[m:n - m] * np.hanning(n - 2 * m)
    vals = _correlate_valid(y, core)  # vals[j]: lag j - m
    i = int(np.argmax(vals))
    frac = 0.0
    if 0 < i < len(vals) - 1:
        a, b, e = vals[i - 1], vals[i], vals[i + 1]
        den = a - 2 * b + e
        if den != 0:
            frac = 0.5 * (a - e) / den
    return float((i - m + frac) * dt)


def _correlate_valid(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """c[j] = sum_i a[i + j] v[i] for j = 0 .. len(a) - len(v), by FFT
    (``scipy.signal.correlate(a, v, "valid")``, which costs a run 0.6 s of
    import; the tests check the two agree)."""
    n = len(a) + len(v) - 1
    size = 1 << (n - 1).bit_length()
    c = np.fft.irfft(np.fft.rfft(a, size) * np.conj(np.fft.rfft(v, size)), size)
    return c[:len(a) - len(v) + 1]


def nrms_pct(d: np.ndarray, y: np.ndarray) -> float:
    """100 rms(y - d) / rms(d), %."""
    den = np.sqrt(np.mean(np.square(d)))
    return float(100 * np.sqrt(np.mean(np.square(y - d))) / den) if den > 0 else float("nan")


def peak_pct(d: np.ndarray, y: np.ndarray) -> float:
    """100 max|y - d| / max|d|, %."""
    den = np.max(np.abs(d))
    return float(100 * np.max(np.abs(y - d)) / den) if den > 0 else float("nan")


def settling_time(t: np.ndarray, x: np.ndarray, band: float = 0.02) -> float:
    """Time after which x stays within +-band of its final value, s."""
    final = x[-1]
    outside = np.nonzero(np.abs(x - final) > band * abs(final))[0]
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else float("nan")


def compute(signals: dict[str, np.ndarray], dt: float, start: float) -> dict:
    """The metrics of a finished run (the names are the project's contract).

    ``signals`` maps telemetry names to arrays (at least t, d, y, tau_hat,
    k_hat; tau_true, k_true, xg_dd, a_abs, y where available)."""
    t = signals["t"]
    n = len(t)
    out: dict = {"steps": int(n), "simulated_s": float(n * dt)}
    if n < 2:
        return out
    sel = t >= start
    if np.count_nonzero(sel) < 4:
        sel = np.ones(n, bool)
    d, y = signals["d"][sel], signals["y"][sel]
    out["delay_ms"] = 1e3 * delay(d, y, dt)
    out["nrms_pct"] = nrms_pct(d, y)
    out["peak_pct"] = peak_pct(d, y)
    for name in ("tau_hat", "k_hat"):
        out[name] = float(signals[name][-1])
        out[f"{name}_settle_s"] = settling_time(t, signals[name])
    for name in ("tau_true", "k_true"):
        v = signals.get(name)
        if v is not None and np.isfinite(v[-1]):
            out[name] = float(v[-1])
    if "xg_dd" in signals and np.any(signals["xg_dd"]):
        out["pga"] = float(np.max(np.abs(signals["xg_dd"])))
        out["peak_base_acceleration"] = float(np.max(np.abs(signals["a_abs"])))
        out["peak_isolator_displacement"] = float(np.max(np.abs(signals["y"])))
    return jsonable(out)  # a metric that cannot be computed is None, not NaN
