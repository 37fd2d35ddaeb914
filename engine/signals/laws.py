"""Displacement laws for d: the sine of Sim 3 and tests A-C, the band-limited
white noise of Sim 1-2 (Sect. 2.3), and the fade-in that starts either at
rest."""
from __future__ import annotations

import math

import numpy as np

from .records import check_grid
from .synthetic import sos_filter

# Band-limited noise (``band_limited_noise``).
NOISE_FILTER_ORDER = 8  # causal Butterworth, -3 dB at the cut-off

def sine(amplitude: float, frequency: float, dt: float, n: int) -> np.ndarray:
    """Sine ``A sin(2 pi f t_k)`` at ``t_k = k dt``, ``k = 0..n-1``.

    Parameters
    ----------
    amplitude : float
        A, m.
    frequency : float
        f, Hz.
    dt : float
        Sample interval, s.
    n : int
        Number of samples.

    Returns
    -------
    numpy.ndarray
        ``n`` samples, m.
    """
    check_grid(dt, n)
    t = np.arange(n) * dt
    return amplitude * np.sin(2.0 * np.pi * frequency * t)


def band_limited_noise(rms: float, cutoff: float, dt: float, n: int, seed: int) -> np.ndarray:
    """Band-limited white noise: Gaussian white noise low-passed at ``cutoff``.

    The paper's identification input (Sect. 2.3, "20 Hz band-limited white
    noise").  Standard normal samples from ``Generator(PCG64(seed))`` go
    through a causal Butterworth low-pass of order ``NOISE_FILTER_ORDER``
    (-3 dB at ``cutoff``, ``|H|^2 = 1 / (1 + (f/cutoff)^16)``).  The first
    ``10 / cutoff`` seconds of the filter's output are discarded, so the
    returned samples are stationary from ``k = 0`` (no start-up transient).
    The result is scaled so that ``sqrt(mean(x**2)) == rms`` exactly.

    Parameters
    ----------
    rms : float
        Root mean square of the returned samples, m.
    cutoff : float
        Cut-off frequency, Hz; must be below the Nyquist frequency ``1/(2 dt)``.
    dt : float
        Sample interval, s.
    n : int
        Number of samples.
    seed : int
        Seed of the generator: the same seed gives the same samples.

    Returns
    -------
    numpy.ndarray
        ``n`` samples, m, starting at a zero crossing (``|x[0]|`` is within
        one step's change of zero).
    """
    check_grid(dt, n)
    nyquist = 0.5 / dt
    if not 0 < cutoff < nyquist:
        raise ValueError(f"noise cut-off {cutoff:g} Hz must be above 0 and below the Nyquist frequency "
                         f"1/(2 dt) = {nyquist:g} Hz of dt = {dt:g} s: lower the cut-off or dt")
    if n == 0:
        return np.zeros(0)
    burn_in = int(math.ceil(10.0 / (cutoff * dt)))
    search = burn_in  # room to find a zero crossing: ten periods of the cut-off
    rng = np.random.Generator(np.random.PCG64(seed))
    white = rng.standard_normal(burn_in + search + n)
    from scipy import signal  # here, not at import: scipy.signal alone takes 0.6 s to import

    sos = signal.butter(NOISE_FILTER_ORDER, cutoff, btype="low", fs=1.0 / dt, output="sos")
    x = sos_filter(sos, white)
    # start at the first zero crossing after the burn-in, so the command
    # begins near zero instead of jumping the actuator to a random value
    tail = x[burn_in:burn_in + search + 1]
    crossings = np.nonzero(np.signbit(tail[:-1]) != np.signbit(tail[1:]))[0]
    start = burn_in + (int(crossings[0]) + 1 if len(crossings) else 0)
    x = x[start:start + n]
    x_rms = math.sqrt(float(np.mean(x * x)))
    return x * (rms / x_rms)


def fade_in(x: np.ndarray, dt: float, ramp: float) -> np.ndarray:
    """x with its first ``ramp`` seconds multiplied by a half-cosine rising from 0 to 1."""
    m = min(len(x), int(round(ramp / dt)))
    if m == 0:
        return x
    out = x.copy()
    out[:m] *= 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / m))
    return out
