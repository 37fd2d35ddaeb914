"""A run's realtime health while it runs: overruns, lateness (p99 over the
last second, worst of the run), the schedule's stretch, the watchdog's
limits, and the round trip of a rig that may be real.

The percentiles are ``engine.run.outcome.percentiles``, the same function
the run's metrics use over the whole run.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import loop
from ..telemetry import COL
from .outcome import percentiles
from .plan import watchdog_limits

HEALTH_PERIOD = 0.2  # s of wall time between two updates of the live realtime health
WINDOW_S = 1.0       # s of test: the health's percentiles are over the steps of the last one


class Health:
    """The live health of one run (``timing`` in its status).

    ``realtime``: the run is paced; ``timed``: its rig may be real, so its
    round trip is measured.  Neither: a fast run on a simulated rig, which
    has no health."""

    def __init__(self, cfg, timed: bool):
        self.cfg = cfg
        self.realtime = cfg.mode == "realtime"
        self.timed = timed
        self.window = max(1, int(round(WINDOW_S / cfg.dt)))   # steps
        self.timing: dict = {}
        self.late_max = 0.0
        self._at = -math.inf

    @property
    def watched(self) -> bool:
        """Whether the run has a health to keep."""
        return self.realtime or self.timed

    def update(self, block: np.ndarray, kept: dict, ls, n: int) -> None:
        """After the drain kept ``block`` (steps up to ``n``)."""
        if not self.watched:
            return
        self.late_max = max(self.late_max, float(np.max(block[:, COL["lateness"]])))
        # the percentiles over the last second are the drain's costliest work:
        # a few times a second is enough for a console, and keeps the drain
        # short (it shares a core with the rig's controller, or an emulator)
        now = time.monotonic()
        if now - self._at >= HEALTH_PERIOD or not self.timing:
            self._at = now
            self.timing = self.figures(kept, ls, n)

    def recent(self, n: int) -> slice:
        """The steps of the last ``WINDOW_S`` up to step ``n``."""
        return slice(max(0, n - self.window), n)

    def figures(self, kept: dict, ls, n: int, recent: dict | None = None) -> dict:
        """The health after ``n`` steps; ``recent``: ``percentiles`` over
        ``self.recent(n)`` when the caller has them already."""
        if recent is None:
            recent = percentiles(kept, self.recent(n), self.realtime, self.timed)
        out = {}
        if self.realtime:
            out = {"overruns": int(ls[loop.L_OVERRUNS]), "overrun_pct": 100.0 * ls[loop.L_OVERRUNS] / max(1, n),
                   "lateness_p99_us": recent["lateness_p99_us"],
                   "lateness_max_us": self.late_max * 1e6, "stretched_s": float(ls[loop.L_STRETCH]),
                   **watchdog_limits(self.cfg)}
        if self.timed:
            out["rtt_p50_us"] = recent["rtt_p50_us"]
            out["rtt_p99_us"] = recent["rtt_p99_us"]
        return out

    def final(self, kept: dict, ls, n: int, whole: dict) -> None:
        """The last word, over the run's last second, once it ended after
        ``n`` steps (``whole``: the whole run's ``percentiles``, which are
        the last second's when the run was no longer)."""
        if self.timing and n > 0:   # the live health is throttled: its last word is the run's end
            self.timing = self.figures(kept, ls, n, whole if n <= self.window else None)
