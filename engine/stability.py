"""The live stability margin of an RTHS loop: how far it is from delay-induced instability.

The loop of an RTHS run, at the interface DOF j of the numerical
substructure (DESIGN.md, "Delay-dependent stability of an RTHS loop")::

    Z(s) d + S(s) y = 0          NS: Z = 1 / [(M s^2 + C s + K)^-1]_jj, its dynamic stiffness at j
    S(s) = k_e + c_e s           the specimen, F = k_e y + c_e y', identified on line from F and y
    y = g e^(-s tau_eff) d       the rig as compensated: its gain and what is left of its lag

On the stability boundary s = i w,

    |Z(i w)| = g |S(i w)|                                  (the crossing frequencies w)
    tau_eff = tau_cr(w) = (-arg(-Z(i w) / S(i w)) mod 2 pi) / w

and the critical delay tau_cr is the least over the crossings.  For one DOF
(Z = k_n - m w^2 + i c w) and S = k_e it is DESIGN.md's formula,
(m w^2 - k_n)^2 + (c w)^2 = k_e^2, tau_cr = atan2(c w, m w^2 - k_n) / w
(Horiuchi et al. 1999; Wallace et al. 2005).  The margin is

    margin = tau_cr / tau_eff

above 1 stable: the effective delay may grow by that factor before the loop
goes unstable.  No crossing (|Z| > g |S| or < at every w): stable
whatever the delay (``inf``, ``delay_independent``); a lead (tau_eff <= 0):
no delay-induced instability (``inf``).

The effective delay and gain are measured, not modelled: the phase delay
and gain of y behind d at the crossing frequency, from y = a d + b d'
fitted over the last ``WINDOW`` s (``rig_response``).
It is what the compensation leaves of the rig's lag, the loop's timing
included (the command for t_{k+1} is sent at t_k and held; d_{k+1} is
integrated with F_k), as the rig really responds.  A model of it from the
EKF's first-order (tau_hat, k_hat) would hand back eq. (19)'s own design,
tau_hat / alpha, whatever the rig does at the crossing frequency (case1's
EADC measures -0.9 ms, over-compensated, where the model says +2.2 ms).

The specimen: F = k_e y + c_e y' + F0 fitted by least squares over the same
window (y' by a central difference over 1 ms); an isolator's hysteresis
enters as its equivalent viscous damping at the amplitude of the window,
c_e >= 0.  A lightly damped specimen at small amplitude is therefore
reported with a small margin even where its hysteresis bounds the motion
once it grows (docs/stability.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


INTERVAL = 0.5   # s of test time between two margins
WINDOW = 2.0     # s of d, y and F each evaluation looks at
MIN_MOTION = 1e-4  # m: rms of y in the window below which k_e is not identified
N_GRID = 4000    # frequencies of the crossing search, log-spaced
DIRECT_MAX_DOF = 16   # above: the interface stiffness through the modes (``_modal``)
MAX_MODAL_CONDITION = 1e8   # cond(V) above which the modes are not trusted


@dataclass(frozen=True)
class Margin:
    """One evaluation of the margin.

    ``margin`` is inf where the loop is stable whatever the delay
    (``delay_independent``: no crossing, ``critical_delay`` inf and
    ``frequency`` NaN) or the rig leads (``effective_delay`` <= 0);
    ``critical_delay`` and ``effective_delay`` in s, ``frequency`` (Hz) of
    the crossing that sets the critical delay."""

    t: float
    margin: float
    critical_delay: float
    effective_delay: float
    frequency: float
    k_e: float
    c_e: float

    @property
    def delay_independent(self) -> bool:
        return math.isnan(self.frequency)

    def as_dict(self) -> dict:
        return {"t": self.t, "margin": self.margin, "critical_delay_ms": 1e3 * self.critical_delay,
                "effective_delay_ms": 1e3 * self.effective_delay, "frequency_hz": self.frequency,
                "k_e": self.k_e, "c_e": self.c_e, "delay_independent": self.delay_independent}

    def describe(self) -> str:
        """One sentence for an event or a reason."""
        specimen = f"specimen k_e = {self.k_e:.4g} N/m, c_e = {self.c_e:.4g} N s/m"
        if self.delay_independent:
            return f"stable whatever the delay (no crossing of the loop's magnitudes; {specimen})"
        if math.isinf(self.margin):
            return (f"no delay-induced instability: y leads d by {-1e3 * self.effective_delay:.3g} ms (critical "
                    f"delay {1e3 * self.critical_delay:.3g} ms at {self.frequency:.3g} Hz; {specimen})")
        return (f"stability margin {self.margin:.3g}: critical delay {1e3 * self.critical_delay:.3g} ms, "
                f"effective delay {1e3 * self.effective_delay:.3g} ms at {self.frequency:.3g} Hz ({specimen})")


def interface_stiffness(M: np.ndarray, C: np.ndarray, K: np.ndarray, j: int, w: np.ndarray) -> np.ndarray:
    """Z(i w) = 1 / [(K - w^2 M + i w C)^-1]_jj, N/m, for each w (rad/s).

    A substructure of more than ``DIRECT_MAX_DOF`` DOFs goes through its
    modes (``_modal``): one eigen-decomposition instead of one n x n solve
    per frequency, 60x faster at 200 DOFs (15 s of a run's start there
    before), agreeing with the solve to 1e-8 relative; the paper's
    two-DOF building keeps the solve, to the last bit."""
    if M.shape[0] > DIRECT_MAX_DOF:
        Z = _modal(M, C, K, j, w)
        if Z is not None:
            return Z
    A = K[None, :, :] - (w ** 2)[:, None, None] * M[None, :, :] + 1j * w[:, None, None] * C[None, :, :]
    e = np.zeros(M.shape[0], dtype=complex)
    e[j] = 1.0
    x = np.linalg.solve(A, np.broadcast_to(e, (len(w), len(e)))[..., None])[..., 0]
    return 1.0 / x[:, j]


def _modal(M: np.ndarray, C: np.ndarray, K: np.ndarray, j: int, w: np.ndarray) -> np.ndarray | None:
    """Z(i w) from the state-space modes of M x'' + C x' + K x = e_j f:
    H_jj(s) = sum_r V_jr (V^-1 b)_r / (s - lambda_r) with A = [[0, I],
    [-M^-1 K, -M^-1 C]] = V diag(lambda) V^-1 and b = [0; M^-1 e_j].  None
    where the modes are too ill-conditioned to trust (a defective A, e.g.
    critically damped modes): the caller then solves per frequency."""
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    b = np.concatenate((np.zeros(n), np.linalg.solve(M, np.eye(n)[:, j])))
    lam, V = np.linalg.eig(A)
    if not np.isfinite(lam).all() or np.linalg.cond(V) > MAX_MODAL_CONDITION:
        return None
    residue = V[j, :] * np.linalg.solve(V, b)
    return 1.0 / (residue[None, :] / (1j * w[:, None] - lam[None, :])).sum(axis=1)


def _fit(x: np.ndarray, target: np.ndarray, dt: float) -> tuple[float, float] | None:
    """(a, b) of target = a x + b x' + c by least squares, x' by a central
    difference over 1 ms (normal equations: a 3 x 3 system, so a window of
    20,000 samples costs well under a millisecond); None where x hardly
    moves (rms below ``MIN_MOTION``) or the data are not finite."""
    m = max(1, int(round(1e-3 / dt)))
    if len(x) < 4 * m + 8 or not np.all(np.isfinite(x + target)) or np.std(x) < MIN_MOTION:
        return None
    v = (x[2 * m:] - x[:-2 * m]) / (2 * m * dt)
    xc, tc = x[m:-m] - np.mean(x[m:-m]), target[m:-m] - np.mean(target[m:-m])  # the constant c, eliminated
    v = v - np.mean(v)
    # the sums by numpy's own reductions, not BLAS: a multi-threaded BLAS
    # spinning beside the loop's busy core slows both down a hundredfold
    sxx, sxv, svv = np.sum(xc * xc), np.sum(xc * v), np.sum(v * v)
    sxt, svt = np.sum(xc * tc), np.sum(v * tc)
    det = sxx * svv - sxv * sxv
    if not det > 0:
        return None
    a, b = (svv * sxt - sxv * svt) / det, (sxx * svt - sxv * sxt) / det
    return (float(a), float(b)) if math.isfinite(a) and math.isfinite(b) else None


def identify_specimen(y: np.ndarray, F: np.ndarray, dt: float) -> tuple[float, float] | None:
    """(k_e in N/m, c_e in N s/m) of F = k_e y + c_e y' + F0 by least squares,
    c_e clipped at 0; None where y hardly moves (rms below ``MIN_MOTION``)."""
    fit = _fit(y, F, dt)
    return None if fit is None else (fit[0], max(0.0, fit[1]))


def rig_response(d: np.ndarray, y: np.ndarray, dt: float) -> tuple[float, float] | None:
    """(a, b) of y = a d + b d' + y0 by least squares: the compensated rig as
    seen from the substructure, a + i w b = g e^(-i w tau) at w (for a delay
    tau and a gain g exactly so on a sine at w; ``delay_and_gain``)."""
    return _fit(d, y, dt)


def delay_and_gain(fit: tuple[float, float], w: float) -> tuple[float, float]:
    """(delay in s, gain) of ``rig_response``'s fit at w (rad/s)."""
    a, b = fit
    return math.atan2(-b * w, a) / w, math.hypot(a, b * w)


def critical_delay(w: np.ndarray, Z: np.ndarray, S: np.ndarray) -> tuple[float, float]:
    """(tau_cr in s, its frequency in Hz) from the responses on the grid w
    (rad/s), crossings refined by linear interpolation in log w; (inf, NaN)
    where |Z| and |S| never cross (module docstring)."""
    with np.errstate(divide="ignore"):   # a zero response (no specimen yet) is -inf: no crossing there
        g = np.log(np.abs(Z)) - np.log(np.abs(S))
    idx = np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
    best = (math.inf, math.nan)
    for i in idx:
        f = g[i] / (g[i] - g[i + 1])   # where g crosses zero between w_i and w_i+1
        wc = math.exp((1 - f) * math.log(w[i]) + f * math.log(w[i + 1]))
        zc, sc = Z[i] + f * (Z[i + 1] - Z[i]), S[i] + f * (S[i + 1] - S[i])
        tau_cr = ((-np.angle(-zc / sc)) % (2 * math.pi)) / wc
        if tau_cr < best[0]:
            best = (float(tau_cr), wc / (2 * math.pi))
    return best


class StabilityMonitor:
    """The margin of one run, evaluated by its owner outside the real-time
    step (the run's drain, ``engine.run.gate``) every ``INTERVAL`` s of test time.

    Parameters
    ----------
    structure : engine.substructure.Structure
        The numerical substructure.
    dt : float
        Control period, s.
    """

    def __init__(self, structure, dt: float):
        self.dt = dt
        self.every = max(1, int(round(INTERVAL / dt)))
        self.window = max(self.every, int(round(WINDOW / dt)))
        self.w = np.geomspace(2 * math.pi * 0.01, math.pi / dt, N_GRID)
        self.Z = interface_stiffness(structure.M, structure.C, structure.K, structure.interface_dof, self.w)

    def evaluate(self, t: float, d: np.ndarray, y: np.ndarray, F: np.ndarray) -> Margin | None:
        """The margin from the last window of d, y (m) and F (N) up to t (s);
        None where the specimen or the rig cannot be identified (no motion)."""
        d, y, F = d[-self.window:], y[-self.window:], F[-self.window:]
        specimen = identify_specimen(y, F, self.dt)
        rig = rig_response(d, y, self.dt)
        if specimen is None or rig is None:
            return None
        k_e, c_e = specimen
        S = k_e + 1j * self.w * c_e
        # the crossing with the rig's gain there, found in two passes: the
        # gain at the crossing of |Z| and |S| moves the crossing a little
        tau_cr, f = critical_delay(self.w, self.Z, S)
        if math.isfinite(f):
            tau_cr, f = critical_delay(self.w, self.Z, delay_and_gain(rig, 2 * math.pi * f)[1] * S)
        # the delay at the crossing; stable whatever the delay: its low-frequency limit
        tau_eff = delay_and_gain(rig, 2 * math.pi * f)[0] if math.isfinite(f) else -rig[1] / (rig[0] or math.nan)
        value = tau_cr / tau_eff if tau_eff > 0 else math.inf
        return Margin(t, value, tau_cr, tau_eff, f, k_e, c_e)
