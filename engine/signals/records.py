"""Ground-motion records from files: a PEER ``.AT2`` (``read_at2``) or a one-
or two-column text/CSV file (``read_text``), and what is done to a record
before a run uses it (``scale_to_pga``, ``resample``).  Accelerations are held
in m/s^2; ``G`` converts from g."""
from __future__ import annotations

import math
import os
import re
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..files import MAX_FILE_BYTES, FileRefused, read_user_file

G = 9.80665
"""Standard gravity, m/s^2."""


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
# Scaling and resampling


BENCHMARK_RECORDS = {
    "el-centro": "El Centro",
    "kobe": "Kobe",
    "morgan-hill": "Morgan Hill",
}
"""The maRTHS benchmark's three ground motions, embedded (``excitation.record``):
its ``*AccelNoScaling.mat`` records, m/s^2, each with its free decay
(FermandoisLab/maRTHS-bmk-RoDeAC, MIT licence: engine/data/marths-LICENSE.txt)."""


def benchmark_record(name: str) -> GroundMotion:
    """One of ``BENCHMARK_RECORDS``, unscaled, from engine/data/marths_records.npz."""
    from importlib import resources

    if name not in BENCHMARK_RECORDS:
        raise ValueError(f"no embedded record {name!r}: choose one of {', '.join(BENCHMARK_RECORDS)}")
    with resources.files("engine").joinpath("data/marths_records.npz").open("rb") as f, np.load(f) as z:
        acc, dt = np.array(z[name], dtype=float), float(z[f"{name}.dt"])
    return GroundMotion(acc=acc, dt=dt, source=f"maRTHS benchmark {BENCHMARK_RECORDS[name]} record", units="m/s2",
                        header={"record": name, "origin": "FermandoisLab/maRTHS-bmk-RoDeAC"})


def scale_by(gm: GroundMotion, factor: float) -> GroundMotion:
    """The record times ``factor`` (the benchmark's ``EQ_intensity``);
    ``header["scale_factor"]`` holds it."""
    if not factor > 0:
        raise ValueError(f"scale factor {factor!r} must be positive")
    return replace(gm, acc=gm.acc * factor, header={**gm.header, "scale_factor": float(factor)})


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
    return scale_by(gm, factor)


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
    check_grid(dt, n)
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
# Helpers


def check_grid(dt: float, n: int) -> None:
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
