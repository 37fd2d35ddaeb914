"""The one factory: an ``ExcitationConfig`` as samples on the run's grid
``t_k = k dt`` (``make_excitation``)."""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..jsonable import jsonable
from .laws import NOISE_FILTER_ORDER, band_limited_noise, fade_in, sine
from .records import (
    SignalFileError, benchmark_record, check_grid, read_at2, read_text, resample, scale_by, scale_to_pga,
)
from .synthetic import synthetic_accelerogram

if TYPE_CHECKING:  # the config tree is only needed for the factory's signature
    from ..config import ExcitationConfig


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
    check_grid(dt, n_steps)
    return _BUILDERS[cfg.kind](cfg, dt, n_steps, data_dirs)


def _sine_excitation(cfg: "ExcitationConfig", dt: float, n_steps: int, data_dirs) -> Excitation:
    nyquist = 0.5 / dt
    if cfg.frequency >= nyquist:
        raise _config_error(f"excitation.frequency = {cfg.frequency:g} Hz is at or above the Nyquist "
                            f"frequency 1/(2 dt) = {nyquist:g} Hz of dt = {dt:g} s: lower excitation.frequency "
                            "or dt", "excitation.frequency", cfg.frequency)
    d = fade_in(sine(cfg.amplitude, cfg.frequency, dt, n_steps + 1), dt, cfg.ramp)
    info = {"kind": "sine", "amplitude_m": cfg.amplitude, "frequency_hz": cfg.frequency,
            "dt": dt, "n_samples": n_steps + 1}
    return Excitation(d=d, xg_dd=None, info=info,
                      description=f"sine {cfg.amplitude:g} m at {cfg.frequency:g} Hz")


def _noise_excitation(cfg: "ExcitationConfig", dt: float, n_steps: int, data_dirs) -> Excitation:
    nyquist = 0.5 / dt
    if cfg.cutoff >= nyquist:
        raise _config_error(f"excitation.cutoff = {cfg.cutoff:g} Hz is at or above the Nyquist frequency "
                            f"1/(2 dt) = {nyquist:g} Hz of dt = {dt:g} s: lower excitation.cutoff or dt",
                            "excitation.cutoff", cfg.cutoff)
    d = fade_in(band_limited_noise(cfg.rms, cfg.cutoff, dt, n_steps + 1, cfg.seed), dt, cfg.ramp)
    info = {"kind": "noise", "rms_m": cfg.rms, "cutoff_hz": cfg.cutoff, "seed": cfg.seed,
            "filter": f"causal Butterworth low-pass, order {NOISE_FILTER_ORDER}, -3 dB at the cut-off",
            "peak_m": float(np.max(np.abs(d))) if d.size else 0.0, "dt": dt, "n_samples": n_steps + 1}
    return Excitation(d=d, xg_dd=None, info=info,
                      description=(f"band-limited white noise, rms {cfg.rms:g} m, cut-off "
                                   f"{cfg.cutoff:g} Hz, seed {cfg.seed}"))


def _config_error(message: str, key: str, value) -> ValueError:
    from ..config import ConfigError   # here: the readers of this package need no pydantic

    return ConfigError(message, key=key, value=value)


def _ground_motion_excitation(cfg: "ExcitationConfig", dt: float, n_steps: int,
                              data_dirs: Sequence[str | os.PathLike] | None) -> Excitation:
    notes: list[str] = []
    if cfg.record is not None:
        gm = benchmark_record(cfg.record)
        fmt, label = "embedded", gm.source
    elif cfg.file is None:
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
    elif cfg.scale is not None:
        gm = scale_by(gm, cfg.scale)
        pga_text = f"x {cfg.scale:g}: PGA {gm.pga_g:.3g} g (recorded {pga_recorded:.3g} g)"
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


# excitation kind -> the function that makes its samples
_BUILDERS = {"sine": _sine_excitation, "noise": _noise_excitation, "ground-motion": _ground_motion_excitation}
