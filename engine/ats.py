"""The adaptive time series compensator (ATS; Chae, Kazemibidokhti, Ricles 2013).

The command is a polynomial in time of the target and its derivatives,

    r_k = a0 d + a1 d' + a2 d''       (d = d_{k+1}, the target for t_{k+1})

whose coefficients are an inverse model of the rig, identified on line by
least squares over a moving window (``window``, 1 s) of the command sent
against the measured response,

    u_{k-1} ~ a0 y_k + a1 y'_k + a2 y''_k

(the pair (r_{k-1}, y_k) is the EKF's: the command held over the step that
ends at t_k, and the measurement at t_k).  a1 is then about the rig's delay
and a0 its inverse gain.

How it is computed, per step, in O(1) whatever the window:

* y is low-pass filtered (Butterworth, 6th order, ``filter_cutoff`` 20 Hz,
  second-order sections designed once in ``parameters``) before it is
  differentiated.  The command goes through an identical filter: the
  filter's own lag (about 31 ms at low frequency for 20 Hz) would
  otherwise be read as the rig's delay; filtering both sides of the
  relation with the same linear filter leaves it unchanged.
* Derivatives are second-order backward differences, of the filtered y
  for the identification and of d for the command:
  x' = (3 x_k - 4 x_{k-1} + x_{k-2}) / (2 dt),
  x'' = (2 x_k - 5 x_{k-1} + 4 x_{k-2} - x_{k-3}) / dt^2.
  Their error is O(dt^2) and adds no lag to first order (first-order
  differences would lag by dt/2 and dt); the same operators on both sides
  keep the identified model and its use consistent.
* The normal equations' sums (the six of phi phi^T and the three of
  phi u, phi = (y, y', y''), and sum u^2) are running sums: the newest
  sample's products are added and those of the sample leaving the window
  subtracted, from a ring of the window's samples.
* Every ``update_every`` steps (16), once the window is full and the
  filtered command's amplitude sqrt(2) rms is at least ``min_amplitude``,
  the coefficients are re-solved: least squares bounded to the ranges
  (a0 0.9-1.1, a1 0-60 ms, a2 0-3.2e-3 s^2), solved exactly in closed form
  by trying each of the 27 faces of the box (each coefficient free, at its
  low or at its high bound) and keeping the feasible one of least residual.
  Clipping an unbounded solution instead would break the combination the
  data do determine: a sine alone fixes a0 - omega^2 a2 and a1, not a0 and
  a2 apart.  Where the window cannot tell solutions apart (a singular
  system, as for that sine), the one nearest the current coefficients is
  kept; a window without information (a regressor identically zero)
  keeps the last coefficients.  The new coefficients then move towards
  the solution by at most ``max_change`` of each range per update.
* Start: a0 = 1, a1 = ``delay`` (the expected delay), a2 = a1^2 / 2 (the
  Taylor series of a delay), each within its range.

Rounding in the running sums grows like sqrt(steps) times the largest
products seen; below the amplitude threshold nothing is solved, so a
quiet window after a large motion cannot act on that residue.

Layout
------
par block (after ``engine.compensator``'s header):

=========  ==================  ==========================================
 0         ``DT``              control period, s
 1         ``N_WINDOW``        window length, samples
 2         ``UPDATE_EVERY``    samples between updates
 3         ``MIN_AMPLITUDE``   amplitude threshold, m
 4-9       ``LO``, ``HI``      bounds: a0 lo, a1 lo, a2 lo, a0 hi, a1 hi, a2 hi
 10-12     ``STEP``            largest change per update of a0, a1, a2
 13-15     ``START``           start values of a0, a1, a2
 16        ``N_SECTIONS``      second-order sections of the filter
 17+       ``SOS``             the sections (6 values each, scipy's layout),
                               then ``ZI`` (2 each): the filter's state in
                               steady state for a unit input
=========  ==================  ==========================================

state block:

=========  ==================  ==========================================
 0         ``PRIMED``          1 once the first call has set the histories
 1         ``COUNT``           samples in the window (up to N_WINDOW)
 2         ``HEAD``            ring slot of the newest sample
 3         ``SINCE``           samples since the last update
 4-6       ``A``               a0, a1, a2
 7         ``U_PREV``          the command sent at the previous step, m
 8-10      ``D_HIST``          d_k, d_{k-1}, d_{k-2} (previous targets)
 11-13     ``YF_HIST``         the last three filtered y
 14-23     ``SUMS``            Syy Syv Sya Svv Sva Saa Syu Svu Sau Suu
                               (y, v = y', a = y'', u: filtered command)
 24-35     ``SCRATCH``         the face solver's 3 x 3 system and right side
 36+       filter state of y (2 per section), of u, then the ring of
           the window's samples (y, v, a, u each)
=========  ==================  ==========================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .config import CompensatorConfig

FILTER_ORDER = 6

# ---- par block -------------------------------------------------------------
DT, N_WINDOW, UPDATE_EVERY, MIN_AMPLITUDE = range(4)
LO = 4          # a0, a1, a2 low bounds; HI = LO + 3 the high bounds
HI = 7
STEP = 10
START = 13
N_SECTIONS = 16
SOS = 17

# ---- state block -----------------------------------------------------------
PRIMED, COUNT, HEAD, SINCE = range(4)
A = 4
U_PREV = 7
D_HIST = 8
YF_HIST = 11
SUMS = 14
SYY, SYV, SYA, SVV, SVA, SAA, SYU, SVU, SAU, SUU = range(SUMS, SUMS + 10)
SCRATCH = 24    # 9 values of the 3 x 3 system, then 3 of the right side
FILTERS = 36
SAMPLE = 4      # values per window sample: y, v, a, u

# a face whose normalised system has a smaller determinant is singular
_SINGULAR = 1e-12
# residuals closer than this fraction of sum u^2 are the same fit
_TIE = 1e-9


def parameters(cfg: CompensatorConfig, dt: float) -> np.ndarray:
    """The ATS par block for ``cfg`` at the control period dt (s)."""
    from scipy import signal  # build time only

    sos = signal.butter(FILTER_ORDER, cfg.filter_cutoff, fs=1.0 / dt, output="sos")
    zi = signal.sosfilt_zi(sos)
    n_sections = sos.shape[0]
    lo = np.array([cfg.a0_range[0], cfg.a1_range[0], cfg.a2_range[0]])
    hi = np.array([cfg.a0_range[1], cfg.a1_range[1], cfg.a2_range[1]])
    start = np.clip([1.0, cfg.delay, 0.5 * cfg.delay ** 2], lo, hi)
    p = np.zeros(SOS + 8 * n_sections)
    p[DT] = dt
    p[N_WINDOW] = round(cfg.window / dt)
    p[UPDATE_EVERY] = cfg.update_every
    p[MIN_AMPLITUDE] = cfg.min_amplitude
    p[LO:LO + 3] = lo
    p[HI:HI + 3] = hi
    p[STEP:STEP + 3] = cfg.max_change * (hi - lo)
    p[START:START + 3] = start
    p[N_SECTIONS] = n_sections
    p[SOS:SOS + 6 * n_sections] = sos.ravel()
    p[SOS + 6 * n_sections:] = zi.ravel()
    return p


def initial_state(p: np.ndarray) -> np.ndarray:
    """The ATS state block: coefficients at their start values, nothing seen yet."""
    n_sections = int(p[N_SECTIONS])
    s = np.zeros(FILTERS + 4 * n_sections + SAMPLE * int(p[N_WINDOW]))
    s[A:A + 3] = p[START:START + 3]
    return s


def window_samples(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The window's samples, oldest first: an (n, 4) array of filtered y, y', y''
    and filtered command u (for checks against a direct least squares)."""
    n, n_window = int(s[COUNT]), int(p[N_WINDOW])
    ring = s[FILTERS + 4 * int(p[N_SECTIONS]):].reshape(n_window, SAMPLE)
    order = (int(s[HEAD]) + 1 + np.arange(n_window)) % n_window if n == n_window else np.arange(n)
    return ring[order].copy()


@njit(cache=True, nogil=True)
def _filter(p, z, x):
    """One sample x through the cascade of second-order sections (transposed
    direct form II, as scipy.signal.sosfilt) with the section states z."""
    for i in range(int(p[N_SECTIONS])):
        c = SOS + 6 * i
        out = p[c] * x + z[2 * i]
        z[2 * i] = p[c + 1] * x - p[c + 4] * out + z[2 * i + 1]
        z[2 * i + 1] = p[c + 2] * x - p[c + 5] * out
        x = out
    return x


@njit(cache=True, nogil=True)
def _prime_filter(p, z, x):
    """The filter's state in steady state for a constant input x."""
    n = int(p[N_SECTIONS])
    zi = SOS + 6 * n
    for j in range(2 * n):
        z[j] = p[zi + j] * x


@njit(cache=True, nogil=True)
def _d1(x0, x1, x2, dt):
    """x' by second-order backward differences of x_k, x_{k-1}, x_{k-2}."""
    return (3.0 * x0 - 4.0 * x1 + x2) / (2.0 * dt)


@njit(cache=True, nogil=True)
def _d2(x0, x1, x2, x3, dt):
    """x'' by second-order backward differences of x_k .. x_{k-3}."""
    return (2.0 * x0 - 5.0 * x1 + 4.0 * x2 - x3) / (dt * dt)


@njit(cache=True, nogil=True)
def _accumulate(s, sign, y, v, a, u):
    s[SYY] += sign * y * y
    s[SYV] += sign * y * v
    s[SYA] += sign * y * a
    s[SVV] += sign * v * v
    s[SVA] += sign * v * a
    s[SAA] += sign * a * a
    s[SYU] += sign * y * u
    s[SVU] += sign * v * u
    s[SAU] += sign * a * u
    s[SUU] += sign * u * u


@njit(cache=True, nogil=True)
def add_sample(p, s, y, v, a, u):
    """Put the sample (y, y', y'', u) into the window and its products into
    the running sums, taking out those of the sample it replaces."""
    n_window = int(p[N_WINDOW])
    ring = FILTERS + 4 * int(p[N_SECTIONS])
    head = (int(s[HEAD]) + 1) % n_window
    j = ring + SAMPLE * head
    if s[COUNT] >= n_window:
        _accumulate(s, -1.0, s[j], s[j + 1], s[j + 2], s[j + 3])
    else:
        s[COUNT] += 1.0
    s[j], s[j + 1], s[j + 2], s[j + 3] = y, v, a, u
    _accumulate(s, 1.0, y, v, a, u)
    s[HEAD] = head


@njit(cache=True, nogil=True)
def _n(s, i, j):
    """Entry (i, j) of the normal matrix sum phi phi^T."""
    if i > j:
        i, j = j, i
    if i == 0:
        return s[SYY + j]
    if i == 1:
        return s[SVV + j - 1]
    return s[SAA]


@njit(cache=True, nogil=True)
def bounded_least_squares(p, s):
    """The coefficients (a0, a1, a2) minimising the window's squared residual
    within the bounds, from the running sums; ok False (and NaNs) when the
    window determines nothing (a regressor identically zero).

    Works on the normal equations scaled to a unit diagonal; tries every
    face of the box -- each coefficient free, or held at its low or high
    bound -- solving for the free ones by Cramer's rule, and keeps the
    feasible solution of least residual (the bounded optimum lies on one
    face).  Where the window cannot tell solutions apart (residuals within
    ``_TIE`` of the sum of u^2: a singular system, e.g. a single sine), the
    one nearest the current coefficients is kept."""
    if not (s[SYY] > 0.0 and s[SVV] > 0.0 and s[SAA] > 0.0):
        return math.nan, math.nan, math.nan, False
    best = math.inf
    for face in range(27):
        a0, a1, a2, cost = _face(p, s, face)
        best = min(best, cost)
    tie = best + _TIE * s[SUU]
    nearest = math.inf
    b0 = b1 = b2 = math.nan
    for face in range(27):
        a0, a1, a2, cost = _face(p, s, face)
        if cost <= tie:
            distance = (((a0 - s[A]) ** 2 * s[SYY] + (a1 - s[A + 1]) ** 2 * s[SVV]
                         + (a2 - s[A + 2]) ** 2 * s[SAA]))
            if distance < nearest:
                nearest = distance
                b0, b1, b2 = a0, a1, a2
    return b0, b1, b2, True


@njit(cache=True, nogil=True)
def _scale(s, i):
    """sqrt of the normal matrix's diagonal entry i: the scale of coefficient i."""
    return math.sqrt(s[SYY] if i == 0 else (s[SVV] if i == 1 else s[SAA]))


@njit(cache=True, nogil=True)
def _face(p, s, face):
    """The least-squares coefficients on one face of the box (face = w0 + 3 w1
    + 9 w2, w_i 0: a_i free, 1: at its low bound, 2: at its high bound) and
    their residual less the constant sum u^2; cost inf where the face's
    system is singular or its solution leaves the box."""
    m = SCRATCH
    for i in range(3):
        si = _scale(s, i)
        fi = _fixed(p, (face // 3 ** i) % 3, i) * si
        if not math.isnan(fi):
            for j in range(3):
                s[m + 3 * i + j] = 1.0 if i == j else 0.0
            s[m + 9 + i] = fi
            continue
        rhs = s[SYU + i] / si
        for j in range(3):
            sj = _scale(s, j)
            fj = _fixed(p, (face // 3 ** j) % 3, j) * sj
            nij = _n(s, i, j) / (si * sj)
            if math.isnan(fj):
                s[m + 3 * i + j] = nij
            else:
                s[m + 3 * i + j] = 0.0
                rhs -= nij * fj
        s[m + 9 + i] = rhs
    c0, c1, c2, solved = _cramer(s, m)
    s0, s1, s2 = _scale(s, 0), _scale(s, 1), _scale(s, 2)
    a0, a1, a2 = c0 / s0, c1 / s1, c2 / s2
    if not (solved and _inside(p, 0, a0) and _inside(p, 1, a1) and _inside(p, 2, a2)):
        return a0, a1, a2, math.inf
    # sum (u - phi a)^2 - sum u^2 = c^T N c - 2 c^T b in the scaled units c_i = s_i a_i
    cost = c0 * c0 + c1 * c1 + c2 * c2 - 2.0 * (c0 * s[SYU] / s0 + c1 * s[SVU] / s1 + c2 * s[SAU] / s2)
    cost += 2.0 * (c0 * c1 * s[SYV] / (s0 * s1) + c0 * c2 * s[SYA] / (s0 * s2) + c1 * c2 * s[SVA] / (s1 * s2))
    return a0, a1, a2, cost


@njit(cache=True, nogil=True)
def _fixed(p, where, i):
    """Coefficient i on a face: NaN (free, where = 0), its low (1) or high (2) bound."""
    if where == 0:
        return math.nan
    return p[LO + i] if where == 1 else p[HI + i]


@njit(cache=True, nogil=True)
def _inside(p, i, a):
    tol = 1e-12 * (1.0 + abs(p[HI + i]))
    return p[LO + i] - tol <= a <= p[HI + i] + tol


@njit(cache=True, nogil=True)
def _cramer(s, m):
    """Solve the 3 x 3 system in s[m:m+9] (rows) with right side s[m+9:m+12]."""
    a, b, c = s[m], s[m + 1], s[m + 2]
    d, e, f = s[m + 3], s[m + 4], s[m + 5]
    g, h, i = s[m + 6], s[m + 7], s[m + 8]
    r0, r1, r2 = s[m + 9], s[m + 10], s[m + 11]
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if not abs(det) > _SINGULAR:
        return 0.0, 0.0, 0.0, False
    x0 = (r0 * (e * i - f * h) - b * (r1 * i - f * r2) + c * (r1 * h - e * r2)) / det
    x1 = (a * (r1 * i - f * r2) - r0 * (d * i - f * g) + c * (d * r2 - r1 * g)) / det
    x2 = (a * (e * r2 - r1 * h) - b * (d * r2 - r1 * g) + r0 * (d * h - e * g)) / det
    return x0, x1, x2, True


@njit(cache=True, nogil=True)
def update(p, s):
    """Re-solve the coefficients and move them towards the solution, at most
    ``STEP`` each; returns True when they were updated."""
    if s[COUNT] < p[N_WINDOW] or math.sqrt(2.0 * s[SUU] / s[COUNT]) < p[MIN_AMPLITUDE]:
        return False
    a0, a1, a2, ok = bounded_least_squares(p, s)
    if not ok or math.isnan(a0):
        return False
    for i, target in ((0, a0), (1, a1), (2, a2)):
        step = p[STEP + i]
        moved = s[A + i] + min(max(target - s[A + i], -step), step)
        s[A + i] = min(max(moved, p[LO + i]), p[HI + i])  # no rounding past a bound
    return True


@njit(cache=True, nogil=True)
def command(p, s, d, y):
    """The ATS command r_k (unsaturated, m) for the target d = d_{k+1} (m),
    after taking in the measurement y = y_k (m) and the command sent last
    step (``s[U_PREV]``, set by the caller after saturation)."""
    dt = p[DT]
    n = int(p[N_SECTIONS])
    zy = s[FILTERS:FILTERS + 2 * n]
    zu = s[FILTERS + 2 * n:FILTERS + 4 * n]
    if s[PRIMED] == 0.0:
        # at rest on the first target and the first reading: no step into
        # the filters or the differences
        _prime_filter(p, zy, y)
        _prime_filter(p, zu, s[A] * d)
        s[D_HIST], s[D_HIST + 1], s[D_HIST + 2] = d, d, d
        s[YF_HIST], s[YF_HIST + 1], s[YF_HIST + 2] = y, y, y
        s[PRIMED] = 1.0
    else:
        # identify: the pair (r_{k-1}, y_k)
        yf = _filter(p, zy, y)
        uf = _filter(p, zu, s[U_PREV])
        y1, y2, y3 = s[YF_HIST], s[YF_HIST + 1], s[YF_HIST + 2]
        add_sample(p, s, yf, _d1(yf, y1, y2, dt), _d2(yf, y1, y2, y3, dt), uf)
        s[YF_HIST], s[YF_HIST + 1], s[YF_HIST + 2] = yf, y1, y2
        s[SINCE] += 1.0
        if s[SINCE] >= p[UPDATE_EVERY]:
            s[SINCE] = 0.0
            update(p, s)
    # compensate: r = a0 d + a1 d' + a2 d''
    d1, d2, d3 = s[D_HIST], s[D_HIST + 1], s[D_HIST + 2]
    r = s[A] * d + s[A + 1] * _d1(d, d1, d2, dt) + s[A + 2] * _d2(d, d1, d2, d3, dt)
    s[D_HIST], s[D_HIST + 1], s[D_HIST + 2] = d, d1, d2
    return r
