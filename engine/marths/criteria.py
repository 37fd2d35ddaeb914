"""The maRTHS evaluation criteria, as the benchmark's ``S5_Evaluation.m``
computes them (Condori Uribe et al. 2023, Sect. 3.7).

Tracking, per actuator i, target xa_t,i against measured xa_m,i:

* J1 -- delay, ``finddelay(xa_t, xa_m) / fs`` (s here; the script reports ms);
* J2 -- NRMS error, std(xa_m - xa_t) / std(xa_t), %;
* J3 -- peak error, max|xa_m - xa_t| / max|xa_t|, %.

Estimation, against the numerical substructure:

* J4 -- the script computes it exactly as J1 (``finddelay(xa1_t, xa1m)``),
  and so does ``evaluate``;
* J5 -- NRMS of the physical part's (X, theta) from the measured strokes,
  xm_hat, against the numerical substructure's, xNum, %;
* J6 -- its peak error, %.

Global, against the reference structure (the whole frame, run beside the test):

* J7 -- NRMS of xm_hat against the reference's (X, theta), %;
* J8 -- NRMS of the numerical substructure's upper storeys (x2, theta2, x3,
  theta3) against the reference's, %;
* J9, J10 -- the peak errors of J7 and J8, %.

Synchronisation (issue 21, item 4; S5_Evaluation.m has no such index):

* sync -- the delay between the actuators' tracking, in samples: actuator
  2's delay to its target minus actuator 1's, (J1,2 - J1,1) fs; 0 when the
  two strokes trail their targets by the same time, whatever that is;
* dof_delay -- the delay of the imposed X and theta behind the numerical
  substructure's, ``finddelay(q_num, q_hat)`` per DOF, in samples (a
  desynchronised pair shows in theta, the difference of the strokes);
* the error of the imposed X and theta is J5 (NRMS of q_hat against q_num).

"Realizable" (``realizable``): no trial's command passes the saturation
limit in volts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .. import metrics


def finddelay(x: np.ndarray, y: np.ndarray) -> int:
    """The lag, in samples, by which ``y`` trails ``x``, as MATLAB's
    ``finddelay(x, y)``: the lag of the largest |normalised cross-correlation|,
    the smallest |lag| among equal maxima; 0 if either signal is all zero."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    norm = np.sqrt(np.sum(x * x) * np.sum(y * y))
    if norm == 0.0:
        return 0
    c = np.abs(signal.correlate(y, x, mode="full", method="fft")) / norm
    lags = signal.correlation_lags(y.size, x.size, mode="full")
    # equal maxima up to the FFT's rounding; the smallest |lag| among them
    best = np.flatnonzero(c >= c.max() * (1 - 1e-12))
    return int(lags[best[np.argmin(np.abs(lags[best]))]])


def nrms_pct(measured: np.ndarray, target: np.ndarray) -> float:
    """std(measured - target) / std(target), % (J2, J5, J7, J8); NaN for a
    target that never moves (a record's quiet start): no scale to divide by,
    as ``engine.metrics.nrms_pct``."""
    spread = np.std(target)
    return float(np.std(measured - target) / spread * 100) if spread > 0 else float("nan")


def peak_pct(measured: np.ndarray, target: np.ndarray) -> float:
    """max|measured - target| / max|target|, % (J3, J6, J9, J10): the
    engine's own peak error (``engine.metrics.peak_pct``, target first)."""
    return metrics.peak_pct(target, measured)


@dataclass(frozen=True)
class Trial:
    """One trial's signals, sampled at fs.

    xa_t, xa_m : (2, n) target and measured strokes, m
    q_hat : (2, n) the physical part's (X, theta) from the measured strokes
    q_num : (2, n) the numerical substructure's (X, theta)
    q_ref : (2, n) the reference structure's (X, theta), or None
    storeys_num, storeys_ref : (4, n) upper storeys' (x2, theta2, x3, theta3), or None
    volts : (2, n) the commands in volts
    """

    fs: float
    xa_t: np.ndarray
    xa_m: np.ndarray
    q_hat: np.ndarray
    q_num: np.ndarray
    volts: np.ndarray
    q_ref: np.ndarray | None = None
    storeys_num: np.ndarray | None = None
    storeys_ref: np.ndarray | None = None


def evaluate(t: Trial) -> dict[str, list[float]]:
    """J1..J10 of a trial (J1, J4 in s, the others in %) and the
    synchronisation figures ``sync`` and ``dof_delay`` (samples, module
    docstring); J7-J10 only with the reference's signals."""
    J = {
        "J1": [finddelay(t.xa_t[i], t.xa_m[i]) / t.fs for i in range(2)],
        "J2": [nrms_pct(t.xa_m[i], t.xa_t[i]) for i in range(2)],
        "J3": [peak_pct(t.xa_m[i], t.xa_t[i]) for i in range(2)],
    }
    J["J4"] = list(J["J1"])   # S5_Evaluation.m: J4 is J1's expression
    J["J5"] = [nrms_pct(t.q_hat[i], t.q_num[i]) for i in range(2)]
    J["J6"] = [peak_pct(t.q_hat[i], t.q_num[i]) for i in range(2)]
    J["sync"] = [(J["J1"][1] - J["J1"][0]) * t.fs]
    J["dof_delay"] = [float(finddelay(t.q_num[i], t.q_hat[i])) for i in range(2)]
    if t.q_ref is not None:
        J["J7"] = [nrms_pct(t.q_hat[i], t.q_ref[i]) for i in range(2)]
        J["J9"] = [peak_pct(t.q_hat[i], t.q_ref[i]) for i in range(2)]
    if t.storeys_num is not None and t.storeys_ref is not None:
        J["J8"] = [nrms_pct(t.storeys_num[i], t.storeys_ref[i]) for i in range(4)]
        J["J10"] = [peak_pct(t.storeys_num[i], t.storeys_ref[i]) for i in range(4)]
    return J


def saturated(volts: np.ndarray, limit: float = 3.8) -> bool:
    """Whether any actuator's command of a trial passed ``limit`` volts."""
    return bool(np.max(np.abs(volts)) > limit)


def realizable(trials_volts, limit: float = 3.8) -> bool:
    """The benchmark's verdict over a set of trials: realizable when no
    trial saturated any actuator's command.

    This is an OR over all trials and actuators of "saturated".  The
    original (S5_Evaluation.m) is an AND of the two actuators
    (``max_signAct1 > sat_limit && max_signAct2 > sat_limit``), and its flag
    is reset by each later trial that does not saturate, so only the last
    trial's verdict survives; that lets a controller that saturates one
    actuator, or saturates in an earlier trial, pass as realizable."""
    return not any(saturated(v, limit) for v in trials_volts)
