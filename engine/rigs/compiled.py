"""Read and write of every rig the run loop drives from compiled code: the
one place that dispatches on the rig kind for the loop.

A rig reaches the compiled loop as ``RigParts(kind, state, par, rng)``: the
simulated rigs (``engine.rigs.simulated``: first-order, servo-hydraulic, ...)
and the network rig (``engine.rigs.network``: OpenFresco's generic TCP
protocol).  ``parts(rig)`` gives them for any rig object that has them
(``kind_code``, ``state``, ``par``, ``rng``); a rig written in Python
has none, and runs through the Python loop of ``engine.run.steps`` instead.

Per step k (DESIGN.md, "The physics in one step")::

    ok, y_k, F_k = rig_read(rig)      # the measurement at t_k
    ...
    ok = rig_write(rig, r_k)          # r_k held over [t_k, t_k+1)

``rig_saturated(rig)``: the rig could not follow during the last step (a
simulated servo-hydraulic valve at its limit; a rig that cannot tell: False).

``ok`` is False only for the network rig, when the rig cannot be reached
any more (the failure is in its state).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .network import NETWORK, RTT, net_read, net_write
from .simulated import sim_read, sim_saturated, sim_truth, sim_write

RigParts = namedtuple("RigParts", "kind state par rng")


def parts(rig) -> RigParts | None:
    """The compiled view of ``rig``, or None for a rig that lives in Python."""
    kind = getattr(rig, "kind_code", None)
    if kind is None:
        return None
    return RigParts(int(kind), rig.state, rig.par, rig.rng)


@njit(cache=True, nogil=True)
def rig_read(rig):
    """(ok, y in m, F in N) at the current time; advances nothing."""
    if rig.kind == NETWORK:
        return net_read(rig.state)
    y, F = sim_read(rig.kind, rig.state, rig.par, rig.rng)
    return True, y, F


@njit(cache=True, nogil=True)
def rig_write(rig, r):
    """Send the command r (m), held for one dt; False if the rig is unreachable."""
    if rig.kind == NETWORK:
        return net_write(rig.state, r)
    sim_write(rig.kind, rig.state, rig.par, rig.rng, r)
    return True


@njit(cache=True, nogil=True)
def rig_truth(rig):
    """The plant's first-order (tau in s, k); NaN for a real rig."""
    if rig.kind == NETWORK:
        return np.nan, np.nan
    return sim_truth(rig.kind, rig.state, rig.par)


@njit(cache=True, nogil=True)
def rig_saturated(rig):
    """The rig reports that it could not follow during the last step (its
    valve at the limit); False for a rig that cannot tell (the network rig:
    OpenFresco's protocol carries no such value)."""
    if rig.kind == NETWORK:
        return False
    return sim_saturated(rig.kind, rig.state)


@njit(cache=True, nogil=True)
def rig_rtt(rig):
    """Round trip of the last reading, s (0 for a simulated rig)."""
    if rig.kind == NETWORK:
        return rig.state[RTT]
    return 0.0
