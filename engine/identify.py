"""System identification of a rig from one of its recordings: the model that
``rig.kind = identified`` plays back (``eadc rehearse``).

From the recorded command r, measurement y and force F of the test part of
a run (the safe state excluded) it estimates

* the first-order model k/(tau s + 1) of eq. (1) -- what the EKF assumes;
* a low-order linear model G(s) e^(-s delay) from r to y, fitted by output
  error (the model simulated from r, exactly as the identified rig would
  play it, against the measured y; unbiased by the noise on y), the order
  chosen by BIC on a validation split (the last ``VALIDATION`` of the
  record, which the fit never saw), limited by the excitation's richness;
* the noise on y, the command-to-measurement delay (cross-correlation of
  y and r, as J1), and where F exists the specimen's stiffness and damping
  F ~ k_s y + c_s y' (least squares).

Richness: a model of p parameters needs an input that is persistently
exciting of order p; each frequency of r identifies two numbers (gain and
phase).  The number of frequencies r carries is counted from its spectrum
as the participation ratio (sum P)^2 / sum P^2 of the Hann-windowed
periodogram, in units of that of one pure tone -- 1 for a sine, about the
number of bins of a broadband signal -- so a single-sine test supports only
the two numbers of a first-order model, and the fit report says so.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import metrics
from .config import ConfigError, IdentifiedModel, RigConfig
from .jsonable import jsonable

VALIDATION = 0.3         # the last 30 % of the record checks the fit
MAX_LINES_COUNTED = 1000  # enough to allow every candidate
# (name, order of den, has a delay) by number of parameters (gain, den, delay)
CANDIDATES = (
    ("first-order", 1, False),
    ("first-order + delay", 1, True),
    ("second-order", 2, False),
    ("second-order + delay", 2, True),
    ("third-order", 3, False),
)


class IdentificationError(ValueError):
    """The recording cannot identify a rig: it does not move, or it is too short."""


@dataclass
class Identified:
    """What a recording says about its rig; ``rig_overrides()`` makes it a rig config."""

    source: str
    dt: float
    steps: int
    model: dict
    noise_rms: float
    tau: float
    k: float
    delay_ms: float
    fit: dict
    specimen: dict = field(default_factory=dict)

    def rig_overrides(self) -> dict:
        """The ``rig`` overrides that make a config play this model."""
        return {"kind": "identified", "model": dict(self.model), "noise_rms": self.noise_rms}

    def as_dict(self) -> dict:
        """For JSON: the model, its fit, the recording it came from."""
        return jsonable({
            "recording": self.source, "dt": self.dt, "steps": self.steps, "model": self.model,
            "first_order": {"tau": self.tau, "k": self.k}, "noise_rms": self.noise_rms,
            "delay_ms": self.delay_ms, "specimen": self.specimen, "fit": self.fit})


def _periodogram(r: np.ndarray) -> np.ndarray:
    """The Hann-windowed periodogram of r about its mean, bins of rfft."""
    x = np.asarray(r, float) - np.mean(r)
    return np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2


def excited_lines(r: np.ndarray) -> float:
    """How many frequencies r carries: the participation ratio of its Hann
    periodogram over that of one pure tone (2 bins)."""
    P = _periodogram(r)
    total = np.sum(P)
    if total == 0:
        return 0.0
    return float(total ** 2 / np.sum(P ** 2) / 2.0)


def strongest_frequencies(r: np.ndarray, dt: float, count: int) -> list[float]:
    """The ``count`` strongest spectral peaks of r, Hz, strongest first."""
    from scipy.signal import find_peaks

    P = _periodogram(r)
    f = np.fft.rfftfreq(len(r), dt)
    peaks, _ = find_peaks(np.concatenate(([0.0], P, [0.0])))
    peaks = peaks - 1
    best = peaks[np.argsort(P[peaks])[::-1][:count]]
    return [float(f[i]) for i in best]


def noise_rms(y: np.ndarray) -> float:
    """White-noise rms on y, m: from the 4th difference (which cancels a smooth
    signal and has 70 times the noise's variance), by its median absolute
    value so that a few steps of fast motion do not count."""
    d4 = np.diff(np.asarray(y, float), 4)
    return float(np.median(np.abs(d4 - np.median(d4))) / 0.6745 / math.sqrt(70.0))


def specimen(y: np.ndarray, F: np.ndarray, dt: float) -> dict:
    """k_s, c_s of F ~ k_s y + c_s y' by least squares (y' from a
    Savitzky-Golay derivative over about 10 ms), with the share of var(F)
    explained; zeros when the record has no specimen force."""
    from scipy.signal import savgol_filter

    F = np.asarray(F, float)
    none = {"stiffness": 0.0, "damping": 0.0, "r2": None}
    if F.size < 8 or not np.any(F) or np.var(F) == 0:
        return {**none, "note": "the recording has no specimen force: the rehearsal rig has no specimen"}
    window = max(7, int(round(0.01 / dt)) | 1)
    v = savgol_filter(y, window, 3, deriv=1, delta=dt)
    A = np.column_stack((y, v))
    (k_s, c_s), *_ = np.linalg.lstsq(A, F, rcond=None)
    r2 = 1.0 - np.var(F - A @ (k_s, c_s)) / np.var(F)
    if r2 < 0.5 or k_s < 0 or c_s < 0:
        return {**none, "r2": float(r2),
                "note": f"F is not a spring-dashpot of y (k_s {k_s:.4g} N/m, c_s {c_s:.4g} N s/m explain "
                        f"{100 * r2:.0f} % of var(F)): the rehearsal rig has no specimen"}
    return {"stiffness": float(k_s), "damping": float(c_s), "r2": float(r2),
            "note": "c_s is the specimen's equivalent viscous damping at the recorded motion "
                    "(a hysteretic specimen's loop area becomes a dashpot)"}


def first_order_arx(r: np.ndarray, y: np.ndarray, dt: float) -> tuple[float, float]:
    """tau, k of y_{k+1} = a y_k + b r_k by least squares (the exact ZOH
    form of eq. (1): a = e^(-dt/tau), b = k (1 - a)); the start of the fit."""
    A = np.column_stack((y[:-1], r[:-1]))
    (a, b), *_ = np.linalg.lstsq(A, y[1:], rcond=None)
    if not 0 < a < 1:
        raise IdentificationError(f"y does not follow r like a stable lag (y_k+1 = {a:.4g} y_k + ...): "
                                  "is this a recording of a rig in displacement control?")
    return -dt / math.log(a), b / (1 - a)


def _model(theta: np.ndarray, order: int, delayed: bool) -> dict:
    """theta = (k, log a_1 .. log a_n[, delay]) -> num, den of k / (1 + a_1 s + ... + a_n s^n)."""
    a = np.exp(theta[1:1 + order])
    return {"num": [float(theta[0])], "den": [float(v) for v in a[::-1]] + [1.0],
            "delay": float(theta[1 + order]) if delayed else 0.0}


def simulate(model: dict, r: np.ndarray, dt: float) -> np.ndarray:
    """y of the identified rig (no noise) driven by r, as a run would see it."""
    from .rigs import make_rig, sim_response

    cfg = RigConfig(kind="identified", model=IdentifiedModel(**model), stroke=5.0)
    rig = make_rig(cfg, dt)
    y, _ = sim_response(rig.kind_code, rig.state, rig.par, rig.rng, np.ascontiguousarray(r, float))
    return y


def _fit(r, y, dt, n_fit, order, delayed, start):
    from scipy.optimize import least_squares

    def residual(theta):
        try:
            ys = simulate(_model(theta, order, delayed), r[:n_fit], dt)
        except (ValueError, ConfigError):  # an unstable trial point
            return np.full(n_fit, 1e3)
        return ys - y[:n_fit]

    lo = [1e-3] + [-25.0] * order + ([0.0] if delayed else [])
    hi = [10.0] + [3.0] * order + ([0.1] if delayed else [])
    theta0 = np.clip(start, lo, hi)
    sol = least_squares(residual, theta0, bounds=(lo, hi), x_scale="jac", xtol=1e-10, ftol=1e-10)
    return sol.x


def _start(tau, k, order, delayed):
    """First guesses: the first-order tau split over the order's lags."""
    lags = [tau * (0.8 if delayed else 1.0)] + [tau * 0.1 ** i for i in range(1, order)]
    coeffs = np.poly1d([1.0])
    for lag in lags:
        coeffs = coeffs * np.poly1d([lag, 1.0])
    a = coeffs.coeffs[::-1][1:]  # a_1 .. a_n of prod(lag s + 1)
    return np.array([k, *np.log(a)] + ([0.2 * tau] if delayed else []))


def fit_models(r: np.ndarray, y: np.ndarray, dt: float, max_parameters: int) -> tuple[dict, list[dict], tuple]:
    """Fit the candidates of at most ``max_parameters`` parameters on the
    first part of the record, score each on the validation part (fit % =
    100 (1 - |y - y_model| / |y - mean y|), BIC = N ln(mse) + p ln N), and
    choose the lowest BIC.  Returns the chosen model, every candidate's
    report and the first-order (tau, k)."""
    n = y.size
    n_fit = int(n * (1 - VALIDATION))
    tau0, k0 = first_order_arx(r[:n_fit], y[:n_fit], dt)
    reports, best, first = [], None, None
    for name, order, delayed in CANDIDATES:
        p = 1 + order + int(delayed)
        if p > max_parameters:
            reports.append({"model": name, "parameters": p, "fitted": False,
                            "why": f"needs {p} parameters; the excitation supports {max_parameters}"})
            continue
        theta = _fit(r, y, dt, n_fit, order, delayed, _start(tau0, k0, order, delayed))
        model = _model(theta, order, delayed)
        ys = simulate(model, r, dt)
        e = (y - ys)[n_fit:]
        yv = y[n_fit:]
        mse = float(np.mean(e ** 2))
        fit_pct = 100.0 * (1.0 - np.linalg.norm(e) / max(np.linalg.norm(yv - np.mean(yv)), 1e-300))
        bic = (n - n_fit) * math.log(max(mse, 1e-300)) + p * math.log(n - n_fit)
        rep = {"model": name, "parameters": p, "fitted": True, "fit_pct": fit_pct,
               "residual_rms": math.sqrt(mse), "bic": bic, **model}
        reports.append(rep)
        if first is None:
            first = (model["den"][0], model["num"][0])
        if best is None or bic < best[0]:
            best = (bic, rep, model)
    return best[2], reports, first


def steps_of_test(signals: dict) -> int:
    """Steps of the test itself: up to the first non-finite d, r or y (the
    safe state's d is NaN)."""
    bad = ~(np.isfinite(signals["d"]) & np.isfinite(signals["r"]) & np.isfinite(signals["y"]))
    return int(np.argmax(bad)) if np.any(bad) else int(bad.size)


def identify(path) -> Identified:
    """Identify the rig of a recorded run (module docstring).

    Parameters
    ----------
    path : str or Path
        An eadc-lab MCAP recording (``engine.recording.load``).

    Raises
    ------
    RecordingError
        Not a readable recording.
    IdentificationError
        Too short, or its command r does not move the rig.
    """
    from .recording import load

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a cut file is read in part; its steps are still good
        rec = load(path)
    s = rec.signals
    dt = float(rec.config["dt"])
    n = steps_of_test(s)
    if n < max(200, int(1.0 / dt)):
        raise IdentificationError(f"{path}: only {n} steps of test ({n * dt:g} s): "
                                  "identification needs at least 1 s and 200 steps of motion")
    r, y = s["r"][:n], s["y"][:n]
    F = s["F"][:n] if "F" in s else np.zeros(n)
    sigma = noise_rms(y)
    if np.std(r) == 0 or np.std(r) < 10 * sigma:
        raise IdentificationError(f"{path}: the command r does not move (rms {np.std(r):.3g} m against "
                                  f"{sigma:.3g} m of noise on y): nothing to identify")
    lines = excited_lines(r)
    n_lines = max(1, min(MAX_LINES_COUNTED, int(round(lines))))
    max_p = 2 * n_lines
    model, reports, (tau, k) = fit_models(r, y, dt, max_p)
    chosen = next(rep for rep in reports if rep.get("fitted") and rep["num"] == model["num"]
                  and rep["den"] == model["den"] and rep["delay"] == model["delay"])
    freqs = strongest_frequencies(r, dt, min(n_lines, 5))
    if n_lines == 1:
        why = (f"r excites one frequency ({freqs[0]:.3g} Hz): one frequency identifies two numbers "
               "(gain and phase), so only the first-order model k/(tau s + 1) is identifiable; record a "
               "richer excitation (band-limited noise, a sweep, several sines) for a higher order")
    else:
        why = (f"r carries about {lines:.0f} frequencies, enough for {max_p} parameters; "
               f"{chosen['model']} has the lowest BIC on the validation part")
    spec = specimen(y, F, dt)
    model = {**model, "specimen_stiffness": spec["stiffness"], "specimen_damping": spec["damping"],
             "source": str(Path(path).name)}
    fit = {"chosen": chosen["model"], "order": len(model["den"]) - 1, "fit_pct": chosen["fit_pct"],
           "residual_rms": chosen["residual_rms"], "criterion": "BIC on the last 30 % (validation)",
           "excitation": {"lines": lines, "frequencies_hz": freqs, "max_parameters": max_p, "why": why},
           "candidates": reports}
    return Identified(source=str(path), dt=dt, steps=n, model=model, noise_rms=sigma, tau=tau, k=k,
                      delay_ms=1e3 * metrics.delay(r, y, dt), fit=fit, specimen=spec)
