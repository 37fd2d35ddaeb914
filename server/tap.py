"""The live tap of a run: its telemetry decimated once, for every viewer.

A ``LiveTap`` subscribes once to a run (``run.subscribe(tap.listener)``:
called on the run's draining thread with each new block of telemetry rows,
columns as ``engine.telemetry.FIELDS``).  It cuts the steps into windows of
``every`` steps (``every = round(1 / (dt * points_per_s))``, at least 1)
and keeps, per window,

* the window's first row (the decimated sample, at step ``k``),
* the minimum and the maximum of every signal over the window, so a peak
  between two samples is never lost to the decimation,
* the wall clock at which the loop ran step ``k`` (its ``t_wall``, put on
  the epoch clock).

Signals are ``SIGNALS``: d / r / y / F, xg_dd, tau_hat / k_hat, the true
values of a simulated rig, the timing columns (lateness, rtt), and the
quantities the interlocks of ``engine.safety`` check, derived from
consecutive rows (``DERIVED``): |r_k|, |y_k|, |F_k|, the rig's tracking
error |r_{k-1} - y_k| and the command rate |r_k - r_{k-1}| / dt, with r_{-1}
= 0 as in the loop.  Their window maxima are the peaks the dashboard's
margin bars show, so a limit approached between two samples is never
hidden by the decimation.

A tap of a run with two actuators (``actuators=2``: rig.kind = marths)
keeps ``WIDE`` after ``SIGNALS``: actuator 2's columns and the DOFs'
(``engine.telemetry.ACTUATOR_2_FIELDS``, ``DOF_FIELDS``), the DOFs'
synchronisation errors imposed minus asked (``SYNC``: X - X_target, theta -
theta_target; their window min and max bound the error's peak), and
actuator 2's interlock quantities derived from its own columns as actuator
1's (``DERIVED_2``: abs_r_2 ... rate_2, with its own r_{-1} = 0), as
its own interlocks see them (rig.safety with rig.actuators[1].safety).

Memory is fixed: at most ``capacity`` windows, allocated at the start.  The
tap keeps the whole run: when a long run would need more windows, pairs of
neighbouring windows merge (``every`` doubles), so the run stays whole at a
coarser resolution.

Consumers (the WebSocket stream, the Rerun logger) each keep their own
cursor, the step of the last window they took, and read with ``since`` at
their own rate.  The listener only appends under a short lock: it never
waits on a consumer, and the loop never waits on either.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from engine.telemetry import ACTUATOR_2_FIELDS, COL, DOF_FIELDS


def json_list(values: np.ndarray) -> list:
    """Values for JSON, which has no NaN or infinity: those become None."""
    return [v if math.isfinite(v) else None for v in values.tolist()]

# telemetry columns taken as they are (a later engine's stability margin
# joins them: a value above 1 is stable, its window minimum is its peak)
COLUMNS = ("t", "d", "r", "y", "F", "xg_dd", "tau_hat", "k_hat", "tau_true", "k_true", "lateness", "rtt") \
    + (("stability_margin",) if "stability_margin" in COL else ()) \
    + ("target",)   # OpenSees' target (NaN in every other run)
# what the interlocks check (engine.safety.check_reading / check_command)
DERIVED = ("abs_r", "abs_y", "abs_F", "abs_error", "rate")
SIGNALS = COLUMNS + DERIVED
INDEX = {name: i for i, name in enumerate(SIGNALS)}
_COLS = np.array([COL[name] for name in COLUMNS])
# a tap of a run with two actuators (rig.kind = marths) also keeps these, after SIGNALS
# (the module docstring): its telemetry columns as they are, then what is derived from them
WIDE_COLUMNS = ACTUATOR_2_FIELDS + DOF_FIELDS
SYNC = ("X_error", "theta_error")      # the DOFs imposed minus asked: X - X_target (m), theta - theta_target (rad)
DERIVED_2 = tuple(f"{name}_2" for name in DERIVED)    # actuator 2's DERIVED, from r_2, y_2, F_2
WIDE = WIDE_COLUMNS + SYNC + DERIVED_2
WIDE_INDEX = {name: len(SIGNALS) + i for i, name in enumerate(WIDE)}
ANY_INDEX = {**INDEX, **WIDE_INDEX}   # a column of either, by name
_WIDE_COLS = np.array([COL[name] for name in WIDE_COLUMNS])
_R, _Y, _F, _T_WALL = COL["r"], COL["y"], COL["F"], COL["t_wall"]
_R_2, _Y_2, _F_2 = COL["r_2"], COL["y_2"], COL["F_2"]
_X, _X_TARGET, _THETA, _THETA_TARGET = COL["X"], COL["X_target"], COL["theta"], COL["theta_target"]


@dataclass(frozen=True)
class Windows:
    """Consecutive windows of a tap, oldest first (copies: the reader owns them).

    ``k``: first step of each window; ``wall``: wall clock (s since the
    epoch) at which the loop ran that step; ``value``, ``lo``, ``hi``: the
    first row, the minimum and the maximum of each signal over the window
    (``(n, len(SIGNALS))``, and ``WIDE`` after them where ``wide``; NaN
    where a signal has no value); ``every``: the window length in steps at
    the time of reading."""

    k: np.ndarray
    wall: np.ndarray
    value: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    every: int
    wide: bool = False    # the columns go on with WIDE (a tap of two actuators)

    def __len__(self) -> int:
        return len(self.k)

    def column(self, name: str) -> np.ndarray:
        """A signal's first value of each window (``SIGNALS``; ``WIDE`` in a
        tap of two actuators)."""
        return self.value[:, ANY_INDEX[name]]


class LiveTap:
    """The decimated, bounded telemetry of one run (see the module docstring).

    Parameters
    ----------
    dt : float
        The run's control period, s.
    points_per_s : float
        Display resolution: windows per simulated second at the start.
    capacity : int
        Windows kept at most (an even number): the tap's memory is fixed at
        about ``capacity * (3 * len(SIGNALS) + 2) * 8`` bytes (with two
        actuators, ``len(SIGNALS) + len(WIDE)``).
    actuators : int
        The run's (``rig.ACTUATORS``): with two, the tap keeps ``WIDE`` too.
    """

    def __init__(self, dt: float, points_per_s: float, capacity: int = 1 << 14, actuators: int = 1):
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity = {capacity}: the tap needs an even number of windows, at least 2")
        self.dt = float(dt)
        self.capacity = capacity
        self.every = max(1, int(round(1.0 / (dt * points_per_s))))
        self.wide = actuators > 1
        width = len(SIGNALS) + (len(WIDE) if self.wide else 0)
        self.width = width
        self._k = np.zeros(capacity, dtype=np.int64)
        self._wall = np.zeros(capacity)
        self._value = np.zeros((capacity, width))
        self._lo = np.zeros((capacity, width))
        self._hi = np.zeros((capacity, width))
        self._n = 0                      # windows complete
        self._open: list | None = None   # the window being filled: [k, wall, value, lo, hi]
        self._seen = 0                   # steps received
        self._origin = math.inf          # epoch time of t_wall = 0, estimated
        self._r_prev = 0.0               # r_{k-1} of the next block's first row
        self._r_2_prev = 0.0             # ... actuator 2's
        self._lock = threading.Lock()
        self.finished = False

    # --- the run's side (its draining thread) ---------------------------------
    def listener(self, rows: np.ndarray) -> None:
        """Take a block of telemetry rows (the run's next steps, in order)."""
        n = len(rows)
        if n == 0 or self.finished:
            return
        now = time.time()
        rows = np.asarray(rows)
        first = self._seen
        self._seen += n
        vals = np.concatenate((rows[:, _COLS], self._derived(rows))
                              + (self._wide(rows) if self.wide else ()), axis=1)
        # t_wall is on the monotonic clock of the run: the last row was
        # written just before the drain read it, so now - its t_wall bounds
        # the epoch of t_wall = 0 from above, and the minimum over blocks
        # tightens the bound
        t_wall = rows[:, _T_WALL]
        self._origin = min(self._origin, now - t_wall[-1])
        wall = self._origin + t_wall
        with self._lock:
            while self._n + (n + self.every - 1) // self.every + 1 > self.capacity:
                self._coarsen()
            self._take(vals, wall, first)

    def _derived(self, rows: np.ndarray) -> np.ndarray:
        """``DERIVED`` of each row: what check_reading and check_command see."""
        r = rows[:, _R]
        out = interlock_quantities(r, rows[:, _Y], rows[:, _F], self._r_prev, self.dt)
        self._r_prev = float(r[-1])
        return out

    def _wide(self, rows: np.ndarray) -> tuple[np.ndarray, ...]:
        """``WIDE`` of each row, in three blocks: the columns, ``SYNC``, ``DERIVED_2``."""
        r_2 = rows[:, _R_2]
        derived_2 = interlock_quantities(r_2, rows[:, _Y_2], rows[:, _F_2], self._r_2_prev, self.dt)
        self._r_2_prev = float(r_2[-1])
        sync = np.column_stack((rows[:, _X] - rows[:, _X_TARGET], rows[:, _THETA] - rows[:, _THETA_TARGET]))
        return rows[:, _WIDE_COLS], sync, derived_2

    def finish(self) -> None:
        """The run has ended: its last, partial window becomes complete."""
        with self._lock:
            if self._open is not None:
                if self._n == self.capacity:
                    self._coarsen()   # an even count: the open window stays open, and now fits
                self._commit_open()
            self.finished = True

    def _take(self, vals: np.ndarray, wall: np.ndarray, first: int) -> None:
        e = self.every
        head = min(len(vals), (-first) % e)   # rows that complete the open window
        if head:
            self._extend_open(vals[:head])
            if (first + head) % e == 0:
                self._commit_open()
        rest, rest_wall, k0 = vals[head:], wall[head:], first + head
        full = len(rest) // e
        if full:
            whole = rest[:full * e].reshape(full, e, -1)
            i = slice(self._n, self._n + full)
            self._k[i] = k0 + e * np.arange(full)
            self._wall[i] = rest_wall[:full * e:e]
            self._value[i] = whole[:, 0]
            self._lo[i] = _nanmin(whole, axis=1)
            self._hi[i] = _nanmax(whole, axis=1)
            self._n += full
        tail = rest[full * e:]
        if len(tail):
            self._open = [k0 + full * e, rest_wall[full * e], tail[0].copy(), _nanmin(tail, 0), _nanmax(tail, 0)]

    def _extend_open(self, rows: np.ndarray) -> None:
        o = self._open
        o[3] = np.fmin(o[3], _nanmin(rows, 0))
        o[4] = np.fmax(o[4], _nanmax(rows, 0))

    def _commit_open(self) -> None:
        k, wall, value, lo, hi = self._open
        i = self._n
        self._k[i], self._wall[i], self._value[i], self._lo[i], self._hi[i] = k, wall, value, lo, hi
        self._n += 1
        self._open = None

    def _coarsen(self) -> None:
        """Merge pairs of windows: half as many, twice as long."""
        n, pairs = self._n, self._n // 2
        odd = n % 2 == 1
        if odd:   # the unpaired last window is the first half of a longer one, still open
            last = [self._k[n - 1], self._wall[n - 1], self._value[n - 1].copy(), self._lo[n - 1].copy(),
                    self._hi[n - 1].copy()]
            if self._open is not None:
                last[3] = np.fmin(last[3], self._open[3])
                last[4] = np.fmax(last[4], self._open[4])
            self._open = last
        both = slice(0, 2 * pairs, 2), slice(1, 2 * pairs, 2)
        self._lo[:pairs] = np.fmin(self._lo[both[0]], self._lo[both[1]])
        self._hi[:pairs] = np.fmax(self._hi[both[0]], self._hi[both[1]])
        self._value[:pairs] = self._value[both[0]]
        self._k[:pairs] = self._k[both[0]]
        self._wall[:pairs] = self._wall[both[0]]
        self._n = pairs
        self.every *= 2

    # --- the consumers' side ----------------------------------------------------
    def since(self, k: int, limit: int = 2000) -> Windows:
        """Complete windows whose first step is after ``k`` (-1: from the
        start), oldest first, at most ``limit`` of them."""
        with self._lock:
            n = self._n
            start = int(np.searchsorted(self._k[:n], k, side="right"))
            i = slice(start, min(n, start + limit))
            return Windows(self._k[i].copy(), self._wall[i].copy(), self._value[i].copy(),
                           self._lo[i].copy(), self._hi[i].copy(), self.every, self.wide)

    def release(self) -> None:
        """Give the windows' memory back: the run is over and no longer the
        newest.  The run still holds ``listener`` and a late reader may
        still hold the tap; both now see an empty, finished tap."""
        with self._lock:
            width = self.width
            self._k, self._wall = np.zeros(0, dtype=np.int64), np.zeros(0)
            self._value, self._lo, self._hi = (np.zeros((0, width)) for _ in range(3))
            self._n, self._open, self.capacity = 0, None, 0
            self.finished = True

    def __len__(self) -> int:
        return self._n

    @property
    def nbytes(self) -> int:
        """Memory the tap holds (fixed at its creation)."""
        return sum(a.nbytes for a in (self._k, self._wall, self._value, self._lo, self._hi))


def interlock_quantities(r: np.ndarray, y: np.ndarray, F: np.ndarray, r_prev: float, dt: float) -> np.ndarray:
    """One actuator's ``DERIVED`` over consecutive steps, as columns: |r_k|,
    |y_k|, |F_k|, |r_{k-1} - y_k| and |r_k - r_{k-1}| / dt
    (engine.safety.check_reading, check_command); ``r_prev``: the command
    before the first of these steps (0 before the run's first)."""
    before = np.concatenate(([r_prev], r[:-1]))
    return np.column_stack((np.abs(r), np.abs(y), np.abs(F), np.abs(before - y), np.abs(r - before) / dt))


def _nanmin(a: np.ndarray, axis: int) -> np.ndarray:
    """Minimum ignoring NaN (a real rig's true values); NaN where all are."""
    return np.fmin.reduce(a, axis=axis)


def _nanmax(a: np.ndarray, axis: int) -> np.ndarray:
    return np.fmax.reduce(a, axis=axis)
