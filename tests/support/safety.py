"""What the safety tests and the network-rig tests share: a short safe state,
a realtime config with the watchdog off, a simulated rig seen only through
the Rig protocol, and the check that a command holds then ramps to rest."""
from __future__ import annotations

import math
import time

import numpy as np

from engine import safety
from engine.rigs import make_rig

SHORT_SAFE_STATE = ["rig.safety.hold_time=0.05", "rig.safety.ramp_time=0.2"]
# for realtime tests about something else than the watchdog, on a machine that may be busy
NO_WATCHDOG = ["max_consecutive_overruns=0", "max_overrun_fraction=1"]


class PythonRig:
    """A simulated rig seen only through the Rig protocol (the per-step path),
    optionally reading NaN from step ``nan_from`` on, or taking ``delay`` s per read."""

    def __init__(self, cfg, nan_from=None, delay=0.0, initial_reading=None):
        self._rig = make_rig(cfg.rig, cfg.dt)
        self.nan_from, self.delay = nan_from, delay
        self.commands = []
        self.steps = 0
        if initial_reading is not None:
            self.initial_reading = initial_reading

    def read(self):
        if self.delay:
            time.sleep(self.delay)
        y, F = self._rig.read()
        if self.nan_from is not None and self.steps >= self.nan_from:
            y = math.nan
        self.steps += 1
        return y, F

    def write(self, r):
        self.commands.append(r)
        self._rig.write(r)

    def close(self):
        pass


def safe_state(rec):
    """(first step of the safe state, hold steps, ramp steps) from the recording's events."""
    events = [e for e in rec.events if e["kind"] == "safe-state"]
    assert len(events) == 2, rec.events
    dt = rec.config["dt"]
    k0 = round(events[0]["t"] / dt)
    k1 = round(events[1]["t"] / dt)
    return k0, k1


def assert_hold_then_ramp(r, k0, k1, cfg):
    """r[k0:] holds r[k0 - 1] for the hold steps, then runs linearly to the rest position."""
    lim = safety.limits(cfg.rig, cfg.dt)
    n_hold = max(1, round(lim["hold_time"] / cfg.dt))
    r_hold = r[k0 - 1] if k0 > 0 else 0.0
    rest = lim["rest_position"]
    assert len(r) == k1 + 1, "the run ends with the step that reaches the rest position"
    np.testing.assert_array_equal(r[k0:k0 + n_hold], r_hold)
    ramp = r[k0 + n_hold:k1 + 1]
    n_ramp = len(ramp)
    assert n_ramp >= round(lim["ramp_time"] / cfg.dt)
    np.testing.assert_allclose(ramp, r_hold + (rest - r_hold) * np.arange(1, n_ramp + 1) / n_ramp, atol=1e-15)
    assert ramp[-1] == rest
