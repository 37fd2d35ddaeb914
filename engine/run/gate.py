"""The live stability margin of an RTHS run and its interlock.

Every ``stability.INTERVAL`` s of the test, the drain evaluates the margin
(``engine.stability``) from the kept d, y and F: into the rows'
``stability_margin`` column, the status, events where it crosses 1, and
the safe state when it falls below ``rig.safety.min_stability_margin``.
In fast mode with that interlock the loop waits before each evaluation's
step (``stop[1]``, ``engine.loop``), so it cannot outrun the gate.
"""
from __future__ import annotations

import math

import numpy as np

from .. import loop, stability
from ..jsonable import jsonable
from ..telemetry import COL

_MARGIN = COL["stability_margin"]


class StabilityGate:
    """The margin of one run (``monitor``: its ``StabilityMonitor``, None:
    a run without a substructure, which has none)."""

    def __init__(self, cfg, monitor: stability.StabilityMonitor | None, stop: np.ndarray):
        self.cfg = cfg
        self.monitor = monitor
        self.stop = stop
        self.limit = cfg.rig.safety.min_stability_margin
        self.margin: stability.Margin | None = None      # the latest
        self.margin_min: stability.Margin | None = None  # the run's least, from metrics_start on
        self.value = math.nan                            # in the rows from the latest evaluation on
        self.reason: str | None = None                   # the interlock's sentence, once it tripped
        self.next_check = 0                              # the step of the next evaluation
        if monitor is not None:
            self.next_check = monitor.every
            stop[1] = monitor.every

    def check(self, block: np.ndarray, consumed: int, written: int, kept: dict, ls, latest: dict) -> list[tuple]:
        """The evaluations due up to step ``written`` (``block``: the rows
        ``consumed..written``, whose margin column it fills); opens the
        loop's gate to the next.  Returns the events as (t, kind, message, values)."""
        column = block[:, _MARGIN]
        column[:] = self.value
        mon = self.monitor
        events: list[tuple] = []
        if mon is None:
            return events
        latest["stability_margin"] = None  # set below once there is one
        while self.next_check <= written:
            m = self.next_check
            self.next_check += mon.every
            in_test = m <= self.cfg.n_steps and not (ls[loop.L_SAFE] != 0 and m > ls[loop.L_SAFE_K0])
            if in_test:
                result = mon.evaluate(m * self.cfg.dt, kept["d"][:m], kept["y"][:m], kept["F"][:m])
                if result is not None:
                    events += self._events(result)
                    column[m - consumed:] = self.value
            if self.stop[0] != loop.STOP_STABILITY:
                # the loop may run to the next evaluation.  A trip leaves the
                # gate shut: the loop, held before step m, meets the stop
                # there, whichever of the two flags it happens to read first
                self.stop[1] = self.next_check
        latest["stability_margin"] = jsonable(self.value)
        return events

    def _events(self, result: stability.Margin) -> list[tuple]:
        """Keep a new margin; events where it crosses 1, the interlock below the limit."""
        before = self.margin
        out = []
        self.margin, self.value = result, result.margin
        # the run's least, from metrics_start on as the other metrics (the
        # first windows are the start's small motion)
        if result.t >= self.cfg.metrics_start and (self.margin_min is None
                                                   or result.margin < self.margin_min.margin):
            self.margin_min = result
        values = {k: v for k, v in result.as_dict().items() if k != "t"}
        if before is None:
            out.append((result.t, "stability", f"live stability margin: {result.describe()}", values))
        elif result.margin < 1.0 <= before.margin:
            out.append((result.t, "stability", "the RTHS loop is predicted unstable (delay-induced): "
                        f"{result.describe()}", values))
        elif before.margin < 1.0 <= result.margin:
            out.append((result.t, "stability", f"the RTHS loop is predicted stable again: {result.describe()}",
                        values))
        limit = self.limit
        if limit is not None and result.margin < limit and self.stop[0] == 0:
            self.reason = (f"stability interlock: margin {result.margin:.3g} below "
                           f"rig.safety.min_stability_margin = {limit:g} ({result.describe()})")
            out.append((result.t, "stability", self.reason, values))
            self.stop[0] = loop.STOP_STABILITY
        return out
