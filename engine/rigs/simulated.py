"""Compiled read / write / truth of the simulated rigs: the one place that
dispatches on the rig kind.

The run loop's compiled kernel calls these each step k (DESIGN.md, "The
physics in one step")::

    y_k, F_k = sim_read(kind, state, par, rng)     # measurement at t_k; advances nothing
    ...
    sim_write(kind, state, par, rng, r_k)          # hold r_k over [t_k, t_k + dt)

so the next ``sim_read`` returns the measurement at t_{k+1}.  ``sim_read``
adds white noise to y and F (each call draws two normals from ``rng``, always,
so the stream does not depend on which noise levels are zero) and, when
enabled, quantises y to 16 bits over +-stroke.  ``sim_truth`` gives the
plant's current first-order (tau, k) for the telemetry, ``sim_saturated``
whether the rig could follow the last command (the servo-hydraulic valve).  ``SimulatedRig``
is the Python owner of the arrays, implementing ``engine.rigs.Rig`` with the
same kernels.

Layout
------
``state`` = header (``STATE_HEADER`` values) + the model's state block;
``par`` = header (``PAR_HEADER`` values) + the model's par block.  The blocks
are documented in ``engine.rigs.first_order``,
``engine.rigs.servo_hydraulic`` and ``engine.rigs.benchmark``.

state header:

====  ==========  ================================================
 0    ``T``       time t_k of the current plant output, s (= n dt)
 1    ``STEP``    number n of writes so far
====  ==========  ================================================

par header:

====  ======================  ===============================================
 0    ``DT``                  control period dt, s
 1    ``NOISE_RMS``           white measurement noise on y, m
 2    ``FORCE_NOISE_RMS``     white measurement noise on F, N
 3    ``QUANTISE``            1: 16-bit quantisation of y over +-stroke, 0: off
 4    ``STROKE``              stroke, m (quantisation range)
 5    ``REFERENCE_FREQUENCY`` frequency of the servo-hydraulic and benchmark truth, Hz
====  ======================  ===============================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import RigConfig
from ..noise import gauss
from . import benchmark, first_order, identified, servo_hydraulic

FIRST_ORDER = 0
SERVO_HYDRAULIC = 1
BENCHMARK = 2
IDENTIFIED = 3
KIND_CODES = {"first-order": FIRST_ORDER, "servo-hydraulic": SERVO_HYDRAULIC, "benchmark": BENCHMARK,
              "identified": IDENTIFIED}
_MODELS = {FIRST_ORDER: first_order, SERVO_HYDRAULIC: servo_hydraulic, BENCHMARK: benchmark,
           IDENTIFIED: identified}

# state header
T = 0
STEP = 1
STATE_HEADER = 2

# par header
DT = 0
NOISE_RMS = 1
FORCE_NOISE_RMS = 2
QUANTISE = 3
STROKE = 4
REFERENCE_FREQUENCY = 5
PAR_HEADER = 6

ADC_LEVELS = 65536  # 16 bits over +-stroke
DEFAULT_REFERENCE_FREQUENCY = 1.0  # Hz


def parameters(cfg: RigConfig, dt: float) -> np.ndarray:
    """The rig's ``par`` array: header followed by the model's par block.

    Parameters
    ----------
    cfg : RigConfig
        A simulated rig (``kind`` first-order, servo-hydraulic or benchmark).
    dt : float
        Control period, s.
    """
    block = _MODELS[KIND_CODES[cfg.kind]].parameters(cfg, dt)
    head = np.empty(PAR_HEADER)
    head[DT] = dt
    head[NOISE_RMS] = cfg.noise_rms
    head[FORCE_NOISE_RMS] = cfg.force_noise_rms
    head[QUANTISE] = 1.0 if cfg.quantise else 0.0
    head[STROKE] = cfg.stroke
    head[REFERENCE_FREQUENCY] = DEFAULT_REFERENCE_FREQUENCY
    return np.concatenate((head, block))


def initial_state(kind: int) -> np.ndarray:
    """The rig's ``state`` array at t = 0, at rest."""
    return np.concatenate((np.zeros(STATE_HEADER), _MODELS[kind].initial_state()))


@njit(cache=True, nogil=True)
def quantised(y, stroke):
    """y (m) through a 16-bit converter spanning +-stroke: step 2 stroke / 65536."""
    q = 2.0 * stroke / ADC_LEVELS
    code = min(max(np.floor(y / q + 0.5), -0.5 * ADC_LEVELS), 0.5 * ADC_LEVELS - 1.0)
    return code * q


@njit(cache=True, nogil=True)
def sim_read(kind, state, par, rng):
    """Measured (y in m, F in N) at the current time t_k; advances nothing.

    Parameters
    ----------
    kind : int
        ``FIRST_ORDER``, ``SERVO_HYDRAULIC`` or ``BENCHMARK``.
    state, par : numpy.ndarray
        The rig's float64 arrays (module docstring).
    rng : numpy.ndarray
        uint64 noise state from ``engine.noise.new_state``; two normals drawn.
    """
    s = state[STATE_HEADER:]
    p = par[PAR_HEADER:]
    if kind == FIRST_ORDER:
        y, F = first_order.output(s, p)
    elif kind == SERVO_HYDRAULIC:
        y, F = servo_hydraulic.output(s, p)
    elif kind == BENCHMARK:
        y, F = benchmark.output(s, p)
    elif kind == IDENTIFIED:
        y, F = identified.output(s, p)
    else:
        raise ValueError("unknown simulated rig kind")
    y += par[NOISE_RMS] * gauss(rng)
    F += par[FORCE_NOISE_RMS] * gauss(rng)
    if par[QUANTISE] != 0.0:
        y = quantised(y, par[STROKE])
    return y, F


@njit(cache=True, nogil=True)
def sim_write(kind, state, par, rng, r):
    """Hold the command r (m) for one dt and advance the plant to t_{k+1}.

    ``rng`` is accepted for a uniform signature; no model draws from it here.
    """
    s = state[STATE_HEADER:]
    p = par[PAR_HEADER:]
    t = state[T]
    dt = par[DT]
    if kind == FIRST_ORDER:
        first_order.advance(s, p, r, t, dt)
    elif kind == SERVO_HYDRAULIC:
        servo_hydraulic.advance(s, p, r, t, dt)
    elif kind == BENCHMARK:
        benchmark.advance(s, p, r, t, dt)
    elif kind == IDENTIFIED:
        identified.advance(s, p, r, t, dt)
    else:
        raise ValueError("unknown simulated rig kind")
    state[STEP] += 1.0
    state[T] = state[STEP] * dt


@njit(cache=True, nogil=True)
def sim_truth(kind, state, par):
    """The plant's current first-order (tau in s, k); NaN where the model has none.

    first-order: the effective tau and k in force at t_k.  servo-hydraulic:
    the equivalent first-order lag of the linearised closed loop at
    ``par[REFERENCE_FREQUENCY]`` (``servo_hydraulic.equivalent_first_order``);
    benchmark: the same of its transfer function (``benchmark.equivalent_at``).
    """
    s = state[STATE_HEADER:]
    p = par[PAR_HEADER:]
    t = state[T]
    dt = par[DT]
    f_ref = par[REFERENCE_FREQUENCY]
    if kind == FIRST_ORDER:
        return first_order.truth(s, p, t, dt, f_ref)
    if kind == SERVO_HYDRAULIC:
        return servo_hydraulic.truth(s, p, t, dt, f_ref)
    if kind == BENCHMARK:
        return benchmark.truth(s, p, t, dt, f_ref)
    if kind == IDENTIFIED:
        return identified.truth(s, p, t, dt, f_ref)
    return math.nan, math.nan


@njit(cache=True, nogil=True)
def sim_saturated(kind, state):
    """True when the rig knows it could not follow during the last step:
    the servo-hydraulic rig's valve at its limit; the linear rigs never."""
    if kind == SERVO_HYDRAULIC:
        return state[STATE_HEADER + servo_hydraulic.SATURATED] != 0.0
    return False


@njit(cache=True, nogil=True)
def sim_response(kind, state, par, rng, r):
    """Drive the rig open-loop with the command sequence r (m): read, then write, each step.

    Returns the measured y (m) and F (N) at t_0 .. t_{n-1}, as the loop would
    see them without estimator or compensator (identification runs, tests).
    """
    n = r.size
    y = np.empty(n)
    F = np.empty(n)
    for i in range(n):
        y[i], F[i] = sim_read(kind, state, par, rng)
        sim_write(kind, state, par, rng, r[i])
    return y, F


class SimulatedRig:
    """A simulated rig: the compiled kernels over arrays this object owns.

    Parameters
    ----------
    kind_code : int
        ``FIRST_ORDER``, ``SERVO_HYDRAULIC`` or ``BENCHMARK``.
    state : numpy.ndarray
        float64 state (layout in the module docstring), updated in place.
    par : numpy.ndarray
        float64 parameters (layout in the module docstring).
    rng : numpy.ndarray
        uint64 noise state from ``engine.noise.new_state``, updated in place.
    description : str
        One line for the run metadata.

    Notes
    -----
    A compiled loop may pass ``kind_code``, ``state``, ``par`` and ``rng`` to
    ``sim_read`` / ``sim_write`` / ``sim_truth`` itself; the arrays are shared,
    so Python calls and compiled calls continue the same run.
    """

    simulated = True   # nothing real moves: the safe state need not be paced (engine.rigs.Rig)

    def __init__(self, kind_code: int, state: np.ndarray, par: np.ndarray,
                 rng: np.ndarray, description: str):
        self.kind_code = int(kind_code)
        self.state = state
        self.par = par
        self.rng = rng
        self.description = description

    @property
    def t(self) -> float:
        """Time of the current plant output, s."""
        return float(self.state[T])

    @property
    def dt(self) -> float:
        """Control period, s."""
        return float(self.par[DT])

    def read(self) -> tuple[float, float]:
        y, F = sim_read(self.kind_code, self.state, self.par, self.rng)
        return float(y), float(F)

    def write(self, r: float) -> None:
        sim_write(self.kind_code, self.state, self.par, self.rng, float(r))

    def saturated(self) -> bool:
        """The rig could not follow during the last step (``sim_saturated``)."""
        return bool(sim_saturated(self.kind_code, self.state))

    def truth(self) -> tuple[float, float]:
        """The plant's current first-order (tau in s, k); NaN where unknown."""
        tau, k = sim_truth(self.kind_code, self.state, self.par)
        return float(tau), float(k)

    def set_reference_frequency(self, f: float) -> None:
        """Frequency (Hz) at which ``truth`` reports the servo-hydraulic and
        benchmark rigs' equivalent first-order lag (default 1 Hz; the first-order rig ignores it)."""
        if not (math.isfinite(f) and f > 0):
            raise ValueError(f"reference frequency = {f!r} Hz: allowed a finite number > 0")
        self.par[REFERENCE_FREQUENCY] = f

    def close(self) -> None:
        pass

    def __repr__(self) -> str:
        return f"SimulatedRig({self.description!r}, t={self.t:g} s)"
