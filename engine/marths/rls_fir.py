"""RLS-FIR, the baseline in RoDeAC's form (Quiroz, Galmez & Fermandois 2024;
FermandoisLab/maRTHS-bmk-RoDeAC: ``Support_files/S3_Controller.m``,
``Offline_calibration.m`` and the "RLS-AC1/2" blocks of
``Model_vmaRHTS_R2019b.slx``).  Decentralised: per actuator,

* a 4-tap FIR inverse: the command from the target and its last three
  values, r = theta . [d, d_-1, d_-2, d_-3] (the model's "Tapped Delay" of
  u_t, newest first, and "Dot Product");
* adapted by recursive least squares with forgetting factor lambda = 1 (the
  model's "RLS" block): theta is fitted so that the command sent is the FIR
  of the measured strokes, u ~ theta . [y, y_-1, y_-2, y_-3] -- the inverse
  of the plant -- with both sides filtered by the same 4th-order 20 Hz
  Butterworth (``butter(4, 20 / (fs / 2))``; "Butterworth Filter" on u_m,
  "Butterworth Filter 2" on u_c), so the noise does not enter the fit:

      e = u_f - theta . phi,   g = P phi / (lambda + phi . P phi),
      P = (P - g phi^T P) / lambda,   theta = theta + g e;

* started from an offline calibration (``calibrate``): theta0 by least
  squares of the targets on [y, y_-1, y_-2, y_-3] over trials run without
  compensation, and P0 = (Phi^T Phi)^-1 (``Offline_calibration.m``; the
  repository then takes the mean over its calibration trials, and so does
  ``calibrate`` over the trials it is given).

The timing, in the engine's labels (``trial``): at step k the strokes y_k
answer the commands up to r_{k-1}, so the pair the RLS learns from is
(r_{k-1}, [y_k, ..., y_{k-3}]) and the command is
r_k = theta . [d_{k+1}, d_k, d_{k-1}, d_{k-2}].  The benchmark's Simulink
model labels targets one sample later (docs/marths.md) and updates theta
from the command of the same step, which closes an algebraic loop through
the filter's direct term; here theta is updated before the command from
data already measured, so the command of step k uses theta_k, learnt up to
r_{k-1}.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

TAPS = 4
BUTTER_ORDER, BUTTER_HZ = 4, 20.0
FORGETTING = 1.0


@dataclass(frozen=True)
class Calibration:
    """Initial taps theta0 (2, 4) and inverse correlation matrices P0 (2, 4, 4), per actuator."""

    theta0: np.ndarray
    P0: np.ndarray


def stored_calibration() -> Calibration:
    """The offline calibration on the benchmark's records
    (``trial.benchmark_calibration``), as engine/data/marths_rls_fir.npz
    stores it: what a run's ``compensator.kind = rls-fir`` starts from."""
    from importlib import resources

    with resources.files("engine").joinpath("data/marths_rls_fir.npz").open("rb") as f, np.load(f) as z:
        return Calibration(theta0=np.array(z["theta0"]), P0=np.array(z["P0"]))


def regressors(y: np.ndarray, taps: int = TAPS) -> np.ndarray:
    """Rows [y_j, y_{j-1}, ..., y_{j-taps+1}] for j = taps-1 .. n-1 (Offline_calibration.m's phi)."""
    return np.column_stack([y[taps - 1 - i:y.size - i] for i in range(taps)])


def fit(target: np.ndarray, measured: np.ndarray, taps: int = TAPS) -> tuple[np.ndarray, np.ndarray]:
    """(theta0, P0) of one actuator's trial: least squares of the targets on
    the measured strokes' regressors, and P0 = (Phi^T Phi)^-1."""
    Phi = regressors(measured, taps)
    theta, *_ = np.linalg.lstsq(Phi, target[taps - 1:], rcond=None)
    return theta, np.linalg.inv(Phi.T @ Phi)


def calibrate(trials: Sequence) -> Calibration:
    """The offline calibration from trials run without compensation
    (``criteria.Trial``s, commands = targets): per actuator, the mean over
    the trials of each trial's (theta0, P0) (``fit``), as the repository's
    paper takes the mean of its calibration set."""
    if not trials:
        raise ValueError("calibrate needs at least one trial run with compensator 'none'")
    thetas = np.zeros((len(trials), 2, TAPS))
    Ps = np.zeros((len(trials), 2, TAPS, TAPS))
    for n, t in enumerate(trials):
        for i in range(2):
            # drop the first sample: the trial's arrays start at rest (target 0, measured 0)
            thetas[n, i], Ps[n, i] = fit(t.xa_t[i, 1:], t.xa_m[i, 1:])
    return Calibration(theta0=thetas.mean(axis=0), P0=Ps.mean(axis=0))


class _Butterworth:
    """The 4th-order 20 Hz Butterworth, one sample at a time (scipy's lfilter with its state)."""

    def __init__(self, fs: float):
        self.b, self.a = signal.butter(BUTTER_ORDER, BUTTER_HZ / (fs / 2))
        self.zi = np.zeros(max(len(self.a), len(self.b)) - 1)

    def __call__(self, x: float) -> float:
        out, self.zi = signal.lfilter(self.b, self.a, [x], zi=self.zi)
        return float(out[0])


def rls_update(theta: np.ndarray, P: np.ndarray, phi: np.ndarray, u: float, lam: float = FORGETTING) -> None:
    """One RLS step in place (the model's RLS block): the FIR theta . phi fitted to u."""
    Pphi = P @ phi
    g = Pphi / (lam + phi @ Pphi)
    theta += g * (u - theta @ phi)
    P[:] = (P - np.outer(g, Pphi)) / lam


class Actuator:
    """One actuator's RLS-FIR compensator."""

    def __init__(self, theta0: np.ndarray, P0: np.ndarray, dt: float):
        self.theta = np.array(theta0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.filter_y, self.filter_r = _Butterworth(1 / dt), _Butterworth(1 / dt)
        self.phi_y = np.zeros(TAPS)        # filtered y_k, y_{k-1}, ...
        self.d = None                      # d_{k+1}, d_k, ... (primed with the first target)
        self.r_prev = 0.0

    def command(self, d_next: float, y: float) -> float:
        self.phi_y = np.r_[self.filter_y(y), self.phi_y[:-1]]
        rf_prev = self.filter_r(self.r_prev)
        rls_update(self.theta, self.P, self.phi_y, rf_prev)
        self.d = np.full(TAPS, d_next) if self.d is None else np.r_[d_next, self.d[:-1]]
        r = float(self.theta @ self.d)
        self.r_prev = r
        return r


class RlsFir:
    """Both actuators' RLS-FIR compensators, started from a ``Calibration``."""

    def __init__(self, calibration: Calibration, dt: float):
        self.acts = [Actuator(calibration.theta0[i], calibration.P0[i], dt) for i in range(2)]

    def command(self, d_next: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array([a.command(d_next[i], y[i]) for i, a in enumerate(self.acts)])
