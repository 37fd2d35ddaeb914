"""Eq. (19)'s alpha of each actuator, chosen offline on calibration trials.

The paper's alpha = 10 puts the lead's pole at alpha / tau_hat: about 29 Hz
for actuator 1 (tau_hat near 55 ms) and 69 Hz for actuator 2 (23 ms), so
actuator 1 gives up its phase lead within the record's band and trails
actuator 2 by 2-3 samples (docs/marths.md).  Each actuator may have its
own alpha; this module chooses it before the test, as the RLS-FIR is
calibrated (``rls_fir.calibrate``): on trials of the records at intensities
other than the test's (0.2 and 0.6 of the record, the test is at 0.4), the
nominal plant, the first 20 s of each.

The choice is a coordinate search over ``GRID``: actuator 1's alpha with
actuator 2's at the grid's first value, then actuator 2's with actuator 1's
chosen.  A pair is better when fewer of its calibration trials put the
actuators more than ``SYNC_LIMIT`` samples apart (the benchmark's stated
challenge), then when its mean J2 over both actuators and every trial is
lower; a tie keeps the smaller alpha, whose lead amplifies the noise less.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import criteria, plant, trial
from .trial import calibration_records  # noqa: F401 - the set choose() is given

GRID = (10.0, 20.0, 40.0, 80.0)
"""The alphas tried for each actuator: the paper's 10 and up."""

SYNC_LIMIT = 1.0
"""Inter-actuator delay (samples) a calibration trial may have; issue 21's goal."""


@dataclass(frozen=True)
class Score:
    """A pair's figures on the calibration trials: how many trials put the
    actuators more than ``SYNC_LIMIT`` apart, the mean J2 (%) over both
    actuators and every trial, and the largest |sync| (samples)."""

    out_of_sync: int
    j2_mean: float
    sync_worst: float

    def key(self) -> tuple[int, float]:
        return self.out_of_sync, self.j2_mean


@dataclass
class Choice:
    """The chosen alpha of each actuator and every pair's score, in the
    order tried."""

    alpha: tuple[float, float]
    scores: dict[tuple[float, float], Score] = field(default_factory=dict)


def score(records: list[np.ndarray], alpha: tuple[float, float], compensator: str = "coupled",
          dt: float = plant.DT) -> Score:
    """``compensator`` (``eadc`` or ``coupled``) with ``alpha`` on the
    calibration ``records`` (ground accelerations, m/s^2, as they are run)."""
    j2, syncs = [], []
    for xg in records:
        t = trial.simulate(xg, compensator, dt=dt, with_reference=False, alpha=alpha).trial
        J = criteria.evaluate(t)
        j2 += J["J2"]
        syncs.append(J["sync"][0])
    return Score(out_of_sync=sum(abs(s) > SYNC_LIMIT for s in syncs), j2_mean=float(np.mean(j2)),
                 sync_worst=float(max(syncs, key=abs)))


def choose(records: list[np.ndarray], compensator: str = "coupled", grid=GRID, dt: float = plant.DT) -> Choice:
    """Each actuator's alpha for ``compensator`` on the calibration
    ``records`` (``trial.calibration_records``), by the module's coordinate search."""
    if compensator not in ("eadc", "coupled"):
        raise ValueError(f"alpha is eq. (19)'s, of the EADCs: compensator must be 'eadc' or 'coupled', "
                         f"not {compensator!r}")
    if not records or not grid:
        raise ValueError("choosing alpha needs at least one calibration record and one alpha to try")
    grid = sorted(grid)
    choice = Choice(alpha=(grid[0], grid[0]))

    def best(pairs):
        for pair in pairs:
            if pair not in choice.scores:
                choice.scores[pair] = score(records, pair, compensator, dt)
        # min keeps the first of equal keys: the smaller alpha, as the grid is tried upwards
        return min(pairs, key=lambda p: choice.scores[p].key())

    a1 = best([(a, grid[0]) for a in grid])[0]
    choice.alpha = best([(a1, a) for a in grid])
    return choice
