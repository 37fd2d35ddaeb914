"""What drives a test: the desired displacement ``d`` or the ground motion ``xg_dd``.

The left-hand end of the paper's Fig. 2.  Either the run prescribes ``d``
directly (a sine, as in Sim 3 and tests A-C, or a band-limited white noise,
as in Sim 1-2), or it feeds a ground acceleration ``xg_dd`` into the
numerical substructure, which turns it into ``d`` (Sect. 4, cases 1-2).

Everything here is a pure function of numbers and arrays; ``make_excitation``
is the one factory that turns an ``ExcitationConfig`` into samples on the
run's grid ``t_k = k dt``.

Ground motions come from

- a PEER strong-motion ``.AT2`` file (``read_at2``), units g;
- a one- or two-column text/CSV file (``read_text``), units g or m/s^2;
- the embedded synthetic accelerogram (``synthetic_accelerogram``): seeded
  Kanai-Tajimi / Clough-Penzien filtered white noise under an envelope, the
  stand-in for the paper's Friuli 1976 record (near-field, rich in 2-5 Hz).

Accelerations are held in m/s^2 throughout; ``G`` converts from g.
"""
from __future__ import annotations

import math
import os
import re
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .files import MAX_FILE_BYTES, FileRefused, read_user_file
from .jsonable import jsonable

if TYPE_CHECKING:  # the config tree is only needed for the factory's signature
    from .config import ExcitationConfig

G = 9.80665
"""Standard gravity, m/s^2."""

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

# Band-limited noise (``band_limited_noise``).
NOISE_FILTER_ORDER = 8  # causal Butterworth, -3 dB at the cut-off

_AT2_HEADER_FORMS = "'4000    0.0100    NPTS, DT' or 'NPTS=  4096, DT= .01000 SEC'"
_NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[Ee][+-]?\d+)?"
_AT2_STYLE_COLUMNS = re.compile(rf"^\s*(\d+)\s+({_NUMBER})\s+NPTS\s*,?\s*DT\b.*$", re.IGNORECASE)
_AT2_STYLE_KEYS = re.compile(
    rf"^\s*NPTS\s*=\s*(\d+)\s*,?\s*DT\s*=\s*({_NUMBER})\s*(?:SEC|S)?\s*,?\s*$", re.IGNORECASE)
_TEXT_SPLIT = re.compile(r"[,;\s]+")
RECORD_DT = (1e-6, 1.0)
"""Sample intervals a record may have, s (recorded accelerograms: 0.005-0.02 s)."""
MAX_LINES = 1_000_000
"""Most lines a ground-motion file may have (a million samples: 83 min at
200 Hz; recorded accelerograms have tens of thousands).  With the size cap
``engine.files.MAX_FILE_BYTES`` it bounds the time a file takes to parse."""


class SignalFileError(ValueError):
    """A ground-motion file cannot be used.

    The message names the file, the line (where one is to blame) and what was
    expected there, so an operator can fix the file or the configuration.

    Parameters
    ----------
    path : str
        The file as given.
    reason : str
        What is wrong and how to fix it.
    line : int, optional
        1-based line number the problem is on.
    """

    def __init__(self, path: str, reason: str, line: int | None = None):
        self.path = str(path)
        self.reason = reason
        self.line = line
        where = f"{self.path}: line {line}" if line is not None else self.path
        super().__init__(f"ground-motion file {where}: {reason}")

    def __reduce__(self):
        # Keep the exception picklable (it may cross from the run's process).
        return (type(self), (self.path, self.reason, self.line))


@dataclass(frozen=True)
class GroundMotion:
    """A ground acceleration record on its own uniform grid.

    Attributes
    ----------
    acc : numpy.ndarray
        Ground acceleration, m/s^2; sample ``i`` is at ``t = i * dt``.
    dt : float
        Sample interval, s.
    source : str
        File name, or ``"synthetic"``.
    units : str
        Units the source was written in: ``"g"`` or ``"m/s2"``.
    header : dict
        JSON-able facts from the source (title lines, declared NPTS, header
        style, first time stamp, generator parameters...).
    path : str or None
        The file read, absolute (symlinks resolved when read from a
        server's data folders); None for a generated record.
    """

    acc: np.ndarray
    dt: float
    source: str
    units: str = "g"
    header: dict = field(default_factory=dict)
    path: str | None = None

    @property
    def npts(self) -> int:
        """Number of samples."""
        return int(self.acc.size)

    @property
    def duration(self) -> float:
        """Time of the last sample, ``(npts - 1) dt``, s."""
        return max(self.npts - 1, 0) * self.dt

    @property
    def pga(self) -> float:
        """Peak ground acceleration max |acc|, m/s^2."""
        return float(np.max(np.abs(self.acc))) if self.npts else 0.0

    @property
    def pga_g(self) -> float:
        """Peak ground acceleration, g."""
        return self.pga / G

    @property
    def time(self) -> np.ndarray:
        """Sample instants ``i dt``, s."""
        return np.arange(self.npts) * self.dt


@dataclass(frozen=True)
class Excitation:
    """The samples that drive one run, on the run's grid ``t_k = k dt``.

    Attributes
    ----------
    d : numpy.ndarray or None
        Desired displacement at ``k = 0..n_steps`` (``n_steps + 1`` values), m;
        set for ``sine`` and ``noise``.
    xg_dd : numpy.ndarray or None
        Ground acceleration at ``k = 0..n_steps - 1`` (``n_steps`` values),
        m/s^2; set for ``ground-motion``.
    description : str
        One line for the run's metadata.
    info : dict
        JSON-able facts: source, original dt, npts, pga_g after scaling, ...
    """

    d: np.ndarray | None
    xg_dd: np.ndarray | None
    description: str
    info: dict


# --------------------------------------------------------------------------
# Displacement laws for d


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
    _check_grid(dt, n)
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
    _check_grid(dt, n)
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


# --------------------------------------------------------------------------
# Ground-motion files


def read_at2(path: str | os.PathLike, data_dirs: Sequence[str | os.PathLike] | None = None) -> GroundMotion:
    """Read a PEER strong-motion ``.AT2`` accelerogram (units g).

    Layout: three free-text header lines, then line 4 giving NPTS and DT in
    one of two styles, ``4000    0.0100    NPTS, DT`` (older NGA files) or
    ``NPTS=  4096, DT= .01000 SEC`` (newer ones), then NPTS values in g,
    any number per line.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    data_dirs : sequence of path-like, optional
        Read only from inside these folders (``engine.files.read_user_file``).

    Returns
    -------
    GroundMotion
        ``acc`` in m/s^2, ``units = "g"``, header with the title lines, the
        declared NPTS and DT and the header style.

    Raises
    ------
    SignalFileError
        The file is missing, unreadable, not a regular file or too large,
        line 4 is in neither style, a value is not a number (naming its line),
        or the number of values is not NPTS.
    """
    name = str(path)
    lines, path = _read_lines(name, data_dirs)
    if len(lines) < 4:
        raise SignalFileError(name, f"the file has {len(lines)} lines; a PEER .AT2 file has 3 title "
                              f"lines, then NPTS and DT on line 4 ({_AT2_HEADER_FORMS}), then the values",
                              line=len(lines) + 1)
    title = [ln.strip() for ln in lines[:3]]
    _refuse_non_acceleration(name, title)
    line4 = lines[3].strip()
    m = _AT2_STYLE_COLUMNS.match(line4)
    style = "NPTS, DT"
    if m is None:
        m = _AT2_STYLE_KEYS.match(line4)
        style = "NPTS=, DT="
    if m is None:
        raise SignalFileError(name, f"expected NPTS and DT as {_AT2_HEADER_FORMS}; found {line4!r}", line=4)
    npts, dt = int(m.group(1)), float(m.group(2))
    if npts <= 0 or not dt > 0:
        raise SignalFileError(name, f"NPTS = {npts} and DT = {dt:g} s must both be positive", line=4)
    _check_record_dt(name, dt, "DT", line=4)

    values = array("d")
    for lineno, text in enumerate(lines[4:], start=5):
        for token in text.split():
            try:
                v = float(token)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise SignalFileError(name, f"{token!r} is not a number; expected acceleration values in g "
                                      f"(NPTS = {npts} of them after line 4)", line=lineno)
            if not math.isfinite(v * G):
                raise SignalFileError(name, _too_large(token, "g"), line=lineno)
            values.append(v)
    if len(values) != npts:
        raise SignalFileError(name, f"declares NPTS = {npts} but {len(values)} values were found after "
                              f"it (lines 5-{len(lines)}); the file is truncated or NPTS is wrong", line=4)
    header = {"title": title, "npts": npts, "dt": dt, "header_style": style}
    return GroundMotion(acc=np.frombuffer(values, np.float64) * G, dt=dt, source=os.path.basename(name),
                        units="g", header=header, path=path)


def read_text(path: str | os.PathLike, dt: float | None = None, units: str = "g",
              data_dirs: Sequence[str | os.PathLike] | None = None) -> GroundMotion:
    """Read a ground acceleration from a one- or two-column text/CSV file.

    Two columns are ``t, a`` (dt from the time column, which must be
    uniformly spaced within 1e-6 relative); one column is ``a`` alone and
    needs ``dt``.  Values may be separated by commas, semicolons or
    whitespace (decimal points, not decimal commas).  Lines starting with
    ``#`` (and anything after a ``#``) are comments; one non-numeric header
    line (e.g. ``time,acc``) is allowed before the data.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    dt : float, optional
        Sample interval of a one-column file, s.  For a two-column file it
        may be given and must then agree with the time column.
    units : {"g", "m/s2"}
        Units of the acceleration column.
    data_dirs : sequence of path-like, optional
        Read only from inside these folders (``engine.files.read_user_file``).

    Returns
    -------
    GroundMotion
        ``acc`` in m/s^2; the first sample is taken as ``t = 0`` (the first
        time stamp is kept in ``header["t0"]``).

    Raises
    ------
    SignalFileError
        Missing, unreadable, empty, not a regular or too large a file, a bad
        line (naming it), more than two columns, a non-uniform time column
        (naming the first offending line), or a one-column file without ``dt``.
    """
    name = str(path)
    if units not in ("g", "m/s2"):
        raise ValueError(f"units = {units!r}: allowed 'g' or 'm/s2'")
    lines, path = _read_lines(name, data_dirs)
    comments: list[str] = []
    header_line: str | None = None
    values = array("d")       # the rows, flat: a Python list per row costs ten times the memory
    row_lines = array("q")
    ncol = 0
    for lineno, raw in enumerate(lines, start=1):
        text, _, comment = raw.partition("#")
        text = text.strip()
        if comment.strip() and not text and len(comments) < 20:
            comments.append(comment.strip())
        if not text:
            continue
        tokens = [tok for tok in _TEXT_SPLIT.split(text) if tok]
        row = _parse_floats(tokens)
        if row is None:
            if not row_lines and header_line is None:
                header_line = text
                continue
            hint = ""
            if any("NPTS" in ln.upper() for ln in lines[:5]):
                hint = "; this looks like a PEER .AT2 file: give it the .AT2 extension"
            raise SignalFileError(name, f"expected {'numbers' if not row_lines else f'{ncol} number(s)'} "
                                  f"separated by commas, semicolons or spaces; found {text[:60]!r}{hint}",
                                  line=lineno)
        if not row_lines:
            ncol = len(row)
            if ncol not in (1, 2):
                raise SignalFileError(name, f"found {ncol} columns; expected one (acceleration) or two "
                                      f"(time in s, acceleration)", line=lineno)
        elif len(row) != ncol:
            raise SignalFileError(name, f"found {len(row)} value(s); the data before has {ncol} column(s)",
                                  line=lineno)
        values.extend(row)
        row_lines.append(lineno)
    if not row_lines:
        raise SignalFileError(name, "the file holds no data: expected one column (acceleration) or two "
                              "(time in s, acceleration)")
    data = np.frombuffer(values, np.float64).reshape(-1, ncol)
    header: dict = {"columns": ncol}
    if header_line is not None:
        header["header_line"] = header_line
    if comments:
        header["comments"] = comments
    if ncol == 1:
        if dt is None:
            raise SignalFileError(name, "the file has one column (acceleration only) and no time column: "
                                  "set excitation.file_dt to its sample interval in s")
        _check_record_dt(name, dt, "excitation.file_dt")
        acc, file_dt = data[:, 0], float(dt)
        header["t0"] = 0.0
    else:
        t, acc = data[:, 0], data[:, 1]
        if t.size < 2:
            raise SignalFileError(name, "a two-column file needs at least two rows to give dt", line=row_lines[0])
        steps = np.diff(t)
        typical = float(np.median(steps))  # robust: one bad stamp does not shift it
        bad = np.flatnonzero(~(np.abs(steps - typical) <= 1e-6 * abs(typical)) | (steps <= 0))
        if bad.size:
            i = int(bad[0]) + 1
            raise SignalFileError(name, f"time column is not uniformly spaced: t = {t[i]:.9g} s follows "
                                  f"{t[i - 1]:.9g} s (step {steps[i - 1]:.9g} s, expected {typical:.9g} s "
                                  f"within 1e-6 relative); resample the record to a uniform step",
                                  line=row_lines[i])
        with np.errstate(over="ignore"):  # a span beyond float64 is refused as an inf step just below
            file_dt = float((t[-1] - t[0]) / (t.size - 1))
        _check_record_dt(name, file_dt, "the time column's step", line=row_lines[1])
        if dt is not None and abs(dt - file_dt) > 1e-6 * file_dt:
            raise SignalFileError(name, f"excitation.file_dt = {dt:g} s disagrees with the time column "
                                  f"(dt = {file_dt:.9g} s): remove excitation.file_dt or fix it")
        header["t0"] = float(t[0])
    scale = G if units == "g" else 1.0
    with np.errstate(over="ignore"):
        acc = np.ascontiguousarray(acc) * scale
    over = np.flatnonzero(~np.isfinite(acc))
    if over.size:
        i = int(over[0])
        raise SignalFileError(name, _too_large(f"{data[i, ncol - 1]:g}", units), line=row_lines[i])
    return GroundMotion(acc=acc, dt=file_dt, source=os.path.basename(name), units=units, header=header, path=path)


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


# --------------------------------------------------------------------------
# Scaling and resampling


def scale_to_pga(gm: GroundMotion, pga_g: float) -> GroundMotion:
    """The record scaled so that max |acc| = ``pga_g`` g.

    Parameters
    ----------
    gm : GroundMotion
        The record.
    pga_g : float
        Target peak ground acceleration, g.

    Returns
    -------
    GroundMotion
        A copy with ``acc`` scaled; ``header["scale_factor"]`` holds the factor.
    """
    if not pga_g > 0:
        raise ValueError(f"target PGA {pga_g!r} g must be positive")
    if gm.pga == 0.0:
        raise ValueError(f"ground motion {gm.source} is zero everywhere: it cannot be scaled to a PGA")
    factor = pga_g * G / gm.pga
    if not math.isfinite(factor):
        raise ValueError(f"ground motion {gm.source} peaks at {gm.pga_g:.3g} g: too small to be scaled to a PGA")
    return replace(gm, acc=gm.acc * factor, header={**gm.header, "scale_factor": float(factor)})


def resample(gm: GroundMotion, dt: float, n: int) -> np.ndarray:
    """The record at ``t_k = k dt``, ``k = 0..n-1``, by linear interpolation.

    Samples at the record's own instants are reproduced exactly; after the
    record's last sample the ground is at rest (zero acceleration).

    Parameters
    ----------
    gm : GroundMotion
        The record, sample ``i`` at ``i gm.dt``.
    dt : float
        Target sample interval, s.
    n : int
        Number of samples.

    Returns
    -------
    numpy.ndarray
        ``n`` accelerations, m/s^2.
    """
    _check_grid(dt, n)
    out = np.zeros(n)
    if gm.npts == 0 or n == 0:
        return out
    # Position on the record's grid; snap to a sample when within rounding.
    u = np.arange(n) * (dt / gm.dt)
    nearest = np.rint(u)
    u = np.where(np.abs(u - nearest) <= 1e-9 * np.maximum(1.0, nearest), nearest, u)
    inside = u <= gm.npts - 1
    ui = u[inside]
    i = np.floor(ui).astype(np.int64)
    w = ui - i
    acc = np.append(gm.acc, 0.0)  # acc[i + 1] exists (with weight 0) at the last sample
    out[inside] = acc[i] * (1.0 - w) + acc[i + 1] * w
    return out


# --------------------------------------------------------------------------
# The factory


def fade_in(x: np.ndarray, dt: float, ramp: float) -> np.ndarray:
    """x with its first ``ramp`` seconds multiplied by a half-cosine rising from 0 to 1."""
    m = min(len(x), int(round(ramp / dt)))
    if m == 0:
        return x
    out = x.copy()
    out[:m] *= 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / m))
    return out


def make_excitation(cfg: "ExcitationConfig", dt: float, n_steps: int,
                    data_dirs: Sequence[str | os.PathLike] | None = None) -> Excitation:
    """Turn the run's excitation configuration into samples on ``t_k = k dt``.

    - ``sine``: ``d`` = ``sine(amplitude, frequency)`` over ``n_steps + 1`` samples;
    - ``noise``: ``d`` = ``band_limited_noise(rms, cutoff, seed)`` over
      ``n_steps + 1`` samples;
    - both faded in over ``ramp`` seconds (``fade_in``) when it is set;
    - ``ground-motion``: the record from ``cfg.file`` (``.AT2`` by its
      extension, any other as text with ``file_dt`` and ``units``) or, with no
      file, ``synthetic_accelerogram(seed)``; scaled to ``pga`` g when set;
      resampled to ``dt`` over ``n_steps`` samples as ``xg_dd``.

    Parameters
    ----------
    cfg : ExcitationConfig
        The ``excitation`` section of the run configuration.
    dt : float
        Control period, s.
    n_steps : int
        Number of control steps of the run.
    data_dirs : sequence of path-like, optional
        The folders ``cfg.file`` must be in (a server's ``--data-dir``): a
        relative name is looked up in them in order, an absolute one must
        resolve inside one of them.  None: any regular file (the CLI).

    Returns
    -------
    Excitation

    Raises
    ------
    SignalFileError
        The ground-motion file cannot be used (under ``data_dirs``, one
        sentence for every file outside the folders or not there, so the
        answer does not tell which server paths exist).
    ValueError
        The configuration does not fit the run's dt (e.g. a frequency at or
        above the Nyquist frequency).
    """
    _check_grid(dt, n_steps)
    nyquist = 0.5 / dt
    if cfg.kind == "sine":
        if cfg.frequency >= nyquist:
            raise ValueError(f"excitation.frequency = {cfg.frequency:g} Hz is at or above the Nyquist frequency "
                             f"1/(2 dt) = {nyquist:g} Hz of dt = {dt:g} s: lower excitation.frequency or dt")
        d = fade_in(sine(cfg.amplitude, cfg.frequency, dt, n_steps + 1), dt, cfg.ramp)
        info = {"kind": "sine", "amplitude_m": cfg.amplitude, "frequency_hz": cfg.frequency,
                "dt": dt, "n_samples": n_steps + 1}
        return Excitation(d=d, xg_dd=None, info=info,
                          description=f"sine {cfg.amplitude:g} m at {cfg.frequency:g} Hz")
    if cfg.kind == "noise":
        if cfg.cutoff >= nyquist:
            raise ValueError(f"excitation.cutoff = {cfg.cutoff:g} Hz is at or above the Nyquist frequency "
                             f"1/(2 dt) = {nyquist:g} Hz of dt = {dt:g} s: lower excitation.cutoff or dt")
        d = fade_in(band_limited_noise(cfg.rms, cfg.cutoff, dt, n_steps + 1, cfg.seed), dt, cfg.ramp)
        info = {"kind": "noise", "rms_m": cfg.rms, "cutoff_hz": cfg.cutoff, "seed": cfg.seed,
                "filter": f"causal Butterworth low-pass, order {NOISE_FILTER_ORDER}, -3 dB at the cut-off",
                "peak_m": float(np.max(np.abs(d))) if d.size else 0.0, "dt": dt, "n_samples": n_steps + 1}
        return Excitation(d=d, xg_dd=None, info=info,
                          description=(f"band-limited white noise, rms {cfg.rms:g} m, cut-off "
                                       f"{cfg.cutoff:g} Hz, seed {cfg.seed}"))
    if cfg.kind == "ground-motion":
        return _ground_motion_excitation(cfg, dt, n_steps, data_dirs)
    raise AssertionError(f"unknown excitation kind {cfg.kind!r}")  # config.py admits only the three


def _ground_motion_excitation(cfg: "ExcitationConfig", dt: float, n_steps: int,
                              data_dirs: Sequence[str | os.PathLike] | None) -> Excitation:
    notes: list[str] = []
    if cfg.file is None:
        gm = synthetic_accelerogram(cfg.seed)
        fmt, label = "synthetic", f"synthetic accelerogram (seed {cfg.seed})"
    else:
        if cfg.file.lower().endswith(".at2"):
            gm = read_at2(cfg.file, data_dirs)
            fmt = "AT2"
            if cfg.units != "g":
                notes.append("excitation.units ignored: .AT2 files are in g")
            if cfg.file_dt is not None and abs(cfg.file_dt - gm.dt) > 1e-6 * gm.dt:
                notes.append(f"excitation.file_dt = {cfg.file_dt:g} s ignored: the file gives DT = {gm.dt:g} s")
        else:
            gm = read_text(cfg.file, dt=cfg.file_dt, units=cfg.units, data_dirs=data_dirs)
            fmt = "text"
            if gm.header.get("t0"):
                notes.append(f"time column starts at {gm.header['t0']:g} s; its first sample is used as t = 0")
        label = gm.source
    pga_recorded = gm.pga_g
    if cfg.pga is not None:
        try:
            gm = scale_to_pga(gm, cfg.pga)
        except ValueError as exc:  # a zero record: the file's fault, not the config's
            raise SignalFileError(cfg.file, f"{exc}; check the file or remove excitation.pga") from None
        pga_text = f"scaled to PGA {cfg.pga:g} g (recorded {pga_recorded:.3g} g)"
    else:
        pga_text = f"PGA {pga_recorded:.3g} g as recorded" if fmt != "synthetic" else f"PGA {pga_recorded:.3g} g"
    xg_dd = resample(gm, dt, n_steps)
    run_span = n_steps * dt  # the run's steps cover [0, n_steps dt)
    truncated = gm.duration > run_span * (1 + 1e-9)
    if truncated:
        notes.append(f"the run covers {run_span:.6g} s of the {gm.duration:.6g} s record")
    elif gm.duration < run_span - dt:
        notes.append(f"the record ends at {gm.duration:.6g} s; xg_dd = 0 after it")
    if dt > gm.dt:
        notes.append(f"dt = {dt:g} s is coarser than the record's {gm.dt:g} s: content above "
                     f"{0.5 / dt:g} Hz aliases")
    description = f"{label}, {gm.npts} pts at {gm.dt:g} s, {pga_text}"
    if truncated:
        description += f", first {run_span:.6g} s used"
    info = {
        "kind": "ground-motion", "format": fmt, "source": gm.source, "path": gm.path,
        "units": gm.units, "original_dt": float(gm.dt), "npts": gm.npts,
        "record_duration_s": float(gm.duration), "pga_g_recorded": float(pga_recorded),
        "pga_g": float(gm.pga_g), "scale_factor": float(gm.header.get("scale_factor", 1.0)),
        "dt": dt, "n_steps": n_steps, "truncated": bool(truncated),
        "header": jsonable(gm.header), "notes": notes,
    }
    if fmt == "synthetic":
        info["seed"] = int(cfg.seed)
    return Excitation(d=None, xg_dd=xg_dd, description=description, info=info)


# --------------------------------------------------------------------------
# Helpers


def _check_grid(dt: float, n: int) -> None:
    if not (isinstance(dt, (int, float, np.floating)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt!r} s must be a positive number")
    if not (isinstance(n, (int, np.integer)) and n >= 0):
        raise ValueError(f"number of samples {n!r} must be an integer >= 0")


def _read_lines(name: str, data_dirs: Sequence[str | os.PathLike] | None) -> tuple[list[str], str]:
    """The file's lines (universal newlines, as text mode reads them) and
    its path, read through ``read_user_file``: a regular file of at most
    ``MAX_FILE_BYTES`` and ``MAX_LINES`` lines."""
    try:
        data, path = read_user_file(name, key="excitation.file", data_dirs=data_dirs)
    except FileRefused as exc:
        raise SignalFileError(name, exc.reason) from None
    n = max(data.count(b"\n"), data.count(b"\r"))  # universal newlines: \r alone ends a line too
    if n > MAX_LINES:
        raise SignalFileError(name, f"has {n:,} lines; a ground-motion file may have at most {MAX_LINES:,} "
                              f"(and {MAX_FILE_BYTES / 2**20:g} MiB): name the record itself")
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline ending the last line starts no new one
    return lines, path


def _check_record_dt(name: str, dt: float, what: str, line: int | None = None) -> None:
    lo, hi = RECORD_DT
    if not lo <= dt <= hi:
        raise SignalFileError(name, f"{what} = {dt:.9g} s is outside {lo:g}-{hi:g} s: a ground-motion record is "
                              "sampled every few ms (0.005-0.02 s); check the file's time unit", line=line)


def _too_large(token: str, units: str) -> str:
    return (f"{token} {units} is too large to be an acceleration (it overflows a float64 in m/s^2); check the "
            "value and the units")


def _refuse_non_acceleration(name: str, title: list[str]) -> None:
    """PEER ships .VT2/.DT2 velocity and displacement files in the same
    layout; refuse them instead of reading velocities as accelerations."""
    text = " ".join(title).upper()
    for kind in ("VELOCITY", "DISPLACEMENT"):
        if f"{kind} TIME HISTORY" in text and "ACCELERATION" not in text:
            raise SignalFileError(name, f"holds a {kind.lower()} time history, not an acceleration: "
                                  "load the matching .AT2 file", line=3 if kind in title[2].upper() else None)


def _parse_floats(tokens: list[str]) -> list[float] | None:
    try:
        row = [float(tok) for tok in tokens]
    except ValueError:
        return None
    if not all(math.isfinite(v) for v in row):
        return None
    return row
