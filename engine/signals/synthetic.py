"""The embedded synthetic accelerogram (the stand-in for the paper's Friuli
1976 record), the Mavroeidis-Papageorgiou pulse, and the causal filters
they and the band-limited noise are made with."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .records import G, GroundMotion

# Synthetic accelerogram (``synthetic_accelerogram``): filter and envelope.
KT_FREQUENCY = 3.5     # Kanai-Tajimi dominant frequency fg, Hz
KT_DAMPING = 0.6       # Kanai-Tajimi damping ratio zeta_g
CP_FREQUENCY = 0.25    # Clough-Penzien high-pass corner ff, Hz
CP_DAMPING = 0.6       # Clough-Penzien damping ratio zeta_f
LOWPASS_FREQUENCY = 15.0  # 2nd-order Butterworth, like a processed record's low-pass, Hz
RISE_FRACTION = 0.15   # envelope rise (t/t1)^2 up to t1 = 0.15 duration (1.5 s of 10 s)
STRONG_END_FRACTION = 0.5  # strong phase from t1 to t2 = 0.5 duration
DECAY_TO = 0.05        # exponential decay from t2 to this level at the end
END_TAPER_FRACTION = 0.05  # half-cosine taper to zero over the last 5 % (0.5 s of 10 s)
_BURN_IN = 10.0        # s of filtered noise discarded so the process starts stationary

# --------------------------------------------------------------------------
# The embedded synthetic accelerogram


def synthetic_accelerogram(seed: int, duration: float = 10.0, dt: float = 0.005,
                           pga_g: float = 0.35) -> GroundMotion:
    """Seeded synthetic accelerogram: the stand-in for the Friuli 1976 record.

    Gaussian white noise from ``Generator(PCG64(seed))`` is filtered by

    - a Kanai-Tajimi filter ``(2 zg wg s + wg^2) / (s^2 + 2 zg wg s + wg^2)``,
      ``fg = 3.5 Hz``, ``zg = 0.6`` (dominant 2-5 Hz content, as in the
      near-field Friuli records);
    - a Clough-Penzien high-pass ``s^2 / (s^2 + 2 zf wf s + wf^2)``,
      ``ff = 0.25 Hz``, ``zf = 0.6`` (no low-frequency drift of the ground
      displacement);
    - a 2nd-order Butterworth low-pass at 15 Hz (like the processing filter
      of a recorded accelerogram);

    all discretised by the bilinear transform and run causally after a 10 s
    burn-in.  The stationary result is shaped by the envelope
    ``(t/t1)^2`` up to ``t1 = 0.15 duration``, 1 up to ``t2 = 0.5 duration``,
    then ``exp(-c (t - t2))`` down to 5 % at the end, with a half-cosine
    taper to zero over the last 5 % of the record.  A baseline correction
    ``e(t) (c1 + c2 t)`` (shaped by the same envelope) is then removed so that
    the ground velocity and displacement are exactly zero at the end
    (integrating the linearly-interpolated record from rest), and the record
    is scaled to ``pga_g``.

    Parameters
    ----------
    seed : int
        Seed: the same seed (and duration, dt) gives the same record.
    duration : float
        Time of the last sample, s; there are ``round(duration/dt) + 1`` samples.
    dt : float
        Sample interval, s; at most 0.02 s (Nyquist above the 15 Hz low-pass).
    pga_g : float
        Peak ground acceleration of the result, g.

    Returns
    -------
    GroundMotion
        ``source = "synthetic"``, header with the seed and the model parameters.

    References
    ----------
    Kanai, K. (1957); Tajimi, H. (1960); Clough, R. W. and Penzien, J.,
    Dynamics of Structures (1975); envelope after Jennings, Housner and
    Tsai (1968).
    """
    if not 0 < dt <= 0.02:
        raise ValueError(f"synthetic accelerogram dt = {dt!r} s: allowed 0 < dt <= 0.02 s")
    if not duration > 10 * dt:
        raise ValueError(f"synthetic accelerogram duration = {duration!r} s must be above 10 dt")
    if not pga_g > 0:
        raise ValueError(f"synthetic accelerogram pga_g = {pga_g!r} must be positive")
    fs = 1.0 / dt
    n = int(round(duration / dt)) + 1
    n_burn = int(round(_BURN_IN / dt))
    rng = np.random.Generator(np.random.PCG64(seed))
    white = rng.standard_normal(n_burn + n)

    x = sos_filter(synthetic_filter(fs), white)[n_burn:]

    t = np.arange(n) * dt
    env = _envelope(t, duration)
    acc = x * env
    # Baseline correction: remove e(t) (c1 + c2 t) so v(T) = 0 and u(T) = 0.
    basis = np.stack([env, env * t])
    m = np.array([_final_velocity_displacement(b, dt) for b in basis]).T  # 2x2: rows v, u
    c = np.linalg.solve(m, np.array(_final_velocity_displacement(acc, dt)))
    acc = acc - c @ basis
    acc *= pga_g * G / np.max(np.abs(acc))
    header = {
        "seed": int(seed), "duration": float(duration), "dt": float(dt), "pga_g": float(pga_g),
        "model": (f"Kanai-Tajimi fg={KT_FREQUENCY} Hz zeta={KT_DAMPING}, Clough-Penzien "
                  f"ff={CP_FREQUENCY} Hz zeta={CP_DAMPING}, Butterworth low-pass {LOWPASS_FREQUENCY} Hz "
                  f"(order 2)"),
        "envelope": (f"(t/{RISE_FRACTION * duration:g})^2 rise, strong to {STRONG_END_FRACTION * duration:g} s, "
                     f"exponential decay to {DECAY_TO:g} at {duration:g} s, cosine taper over the last "
                     f"{END_TAPER_FRACTION * duration:g} s; baseline-corrected to end at rest"),
    }
    return GroundMotion(acc=acc, dt=float(dt), source="synthetic", units="g", header=header)


def mavroeidis_papageorgiou(peak_velocity: float, frequency: float, gamma: float = 2.0, phase: float = 0.0,
                            t_peak: float = 2.0, duration: float = 10.0, dt: float = 0.005) -> GroundMotion:
    """A near-fault velocity pulse (Mavroeidis and Papageorgiou 2003) as a ground acceleration.

    The ground velocity is, for |t - t_peak| <= gamma / (2 f),

        v(t) = (A / 2) (1 + cos(2 pi f (t - t_peak) / gamma)) cos(2 pi f (t - t_peak) + phase)

    and 0 outside; the acceleration returned is its exact derivative, so
    the ground velocity peaks at about A and returns to zero.

    Parameters
    ----------
    peak_velocity : float
        A, m/s.
    frequency : float
        Pulse frequency f, Hz.
    gamma : float
        Oscillatory character (about the number of half cycles), > 1.
    phase : float
        Phase nu, rad.
    t_peak : float
        Time of the envelope's peak, s.
    duration, dt : float
        Time of the last sample and sample interval, s.

    Returns
    -------
    GroundMotion
        In m/s^2, ``source = "mavroeidis-papageorgiou"``.

    References
    ----------
    G. P. Mavroeidis, A. S. Papageorgiou, "A mathematical representation of
    near-fault ground motions", Bull. Seismol. Soc. Am. 93(3), 1099-1131, 2003.
    """
    if not (peak_velocity > 0 and frequency > 0 and gamma > 1 and dt > 0 and duration > 0):
        raise ValueError("mavroeidis_papageorgiou: peak_velocity, frequency, dt and duration must be > 0, gamma > 1")
    t = np.arange(int(round(duration / dt)) + 1) * dt
    w = 2.0 * np.pi * frequency
    u = t - t_peak
    inside = np.abs(u) <= gamma / (2.0 * frequency)
    envelope = 1.0 + np.cos(w * u / gamma)
    acc = -0.5 * peak_velocity * w * (np.sin(w * u / gamma) / gamma * np.cos(w * u + phase)
                                      + envelope * np.sin(w * u + phase))
    acc = np.where(inside, acc, 0.0)
    header = {"peak_velocity": peak_velocity, "frequency": frequency, "gamma": gamma, "phase": phase,
              "t_peak": t_peak}
    return GroundMotion(acc, dt, "mavroeidis-papageorgiou", "m/s2", header)


def synthetic_filter(fs: float) -> np.ndarray:
    """The synthetic accelerogram's filter as second-order sections (rows
    ``[b0, b1, b2, 1, a1, a2]``, as ``scipy.signal.sosfilt`` takes them):
    Kanai-Tajimi, Clough-Penzien and a 2nd-order Butterworth low-pass, each
    a biquad in s taken to z by the bilinear transform.

    Written out rather than taken from scipy.signal (which the tests check it
    against) because importing scipy.signal costs a run 0.6 s of start-up,
    and case1/case2 need this filter on every run."""
    wg, zg = 2 * np.pi * KT_FREQUENCY, KT_DAMPING
    wf, zf = 2 * np.pi * CP_FREQUENCY, CP_DAMPING
    wc = 2 * fs * math.tan(math.pi * LOWPASS_FREQUENCY / fs)  # pre-warped, as scipy.signal.butter does
    return np.array([
        _bilinear_biquad((0.0, 2 * zg * wg, wg ** 2), (1.0, 2 * zg * wg, wg ** 2), fs),   # Kanai-Tajimi
        _bilinear_biquad((1.0, 0.0, 0.0), (1.0, 2 * zf * wf, wf ** 2), fs),               # Clough-Penzien
        _bilinear_biquad((0.0, 0.0, wc ** 2), (1.0, math.sqrt(2.0) * wc, wc ** 2), fs),   # Butterworth
    ])


def _bilinear_biquad(b, a, fs: float) -> np.ndarray:
    """(b0 s^2 + b1 s + b2) / (a0 s^2 + a1 s + a2) with s = 2 fs (z - 1)/(z + 1):
    one digital section, normalised to a0 = 1."""
    c = 2.0 * fs
    c2 = c * c
    num = (b[0] * c2 + b[1] * c + b[2], 2.0 * (b[2] - b[0] * c2), b[0] * c2 - b[1] * c + b[2])
    den = (a[0] * c2 + a[1] * c + a[2], 2.0 * (a[2] - a[0] * c2), a[0] * c2 - a[1] * c + a[2])
    return np.array([*num, *den]) / den[0]


@njit(cache=True)
def sos_filter(sos, x):
    """Filter x through second-order sections (direct form II transposed),
    from rest: what ``scipy.signal.sosfilt(sos, x)`` computes."""
    y = x.copy()
    for i in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]
        z1 = 0.0
        z2 = 0.0
        for k in range(y.shape[0]):
            xk = y[k]
            yk = b0 * xk + z1
            z1 = b1 * xk - a1 * yk + z2
            z2 = b2 * xk - a2 * yk
            y[k] = yk
    return y


def _envelope(t: np.ndarray, duration: float) -> np.ndarray:
    t1 = RISE_FRACTION * duration
    t2 = STRONG_END_FRACTION * duration
    c = math.log(1.0 / DECAY_TO) / (duration - t2)
    env = np.where(t < t1, (t / t1) ** 2, np.where(t <= t2, 1.0, np.exp(-c * (t - t2))))
    t_taper = (1.0 - END_TAPER_FRACTION) * duration
    tail = t > t_taper
    env[tail] *= 0.5 * (1.0 + np.cos(np.pi * (t[tail] - t_taper) / (duration - t_taper)))
    return env


def _final_velocity_displacement(acc: np.ndarray, dt: float) -> tuple[float, float]:
    """Velocity and displacement at the last sample, from rest, of the
    linearly interpolated acceleration (exact for piecewise-linear acc)."""
    a0, a1 = acc[:-1], acc[1:]
    dv = 0.5 * dt * (a0 + a1)
    v = np.concatenate([[0.0], np.cumsum(dv)])
    du = dt * v[:-1] + dt * dt * (a0 / 3.0 + a1 / 6.0)
    return float(v[-1]), float(np.sum(du))
