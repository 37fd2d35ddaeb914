"""The loop's thread: load the kernels before the clock starts, then step.

A rig the compiled code can drive (``engine.rigs.compiled``) runs the whole
test inside ``engine.loop.run_steps`` without the GIL; a rig written in
Python runs ``python_loop``, the same skeleton around the same compiled
pieces; OpenSees drives its split step (``engine.opensees_run``).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import loop, opensees_run
from ..config import RigConfig
from ..rigs import RigLinkError, make_rig
from ..rigs.compiled import parts as compiled_parts
from .build import Parts


def warm(p: Parts, dt: float) -> None:
    """Load every kernel the loop calls before the clock starts, so step
    0 is not late by the time it takes to load them: the same calls on
    a loop of zero steps and on throwaway copies of the arrays."""
    lp = loop.new_loop(dt, 0, False, False, 0, 1, 1.0, p.lp.safety)
    ring = loop.new_ring(1, 1)
    if p.marths is not None:   # its step is Python, around kernels it calls one by one
        p.marths.warm(lp)
        return
    if p.site is not None:
        # the split step (engine.opensees_run) on throwaway copies: step 0, then the end.
        # It reads and writes the rig, so a rig that may be real (the network
        # rig) is stood in for by a simulated one: nothing reaches the controller
        if p.simulated:
            rig = p.compiled._replace(state=p.compiled.state.copy(), rng=np.copy(p.compiled.rng))
        else:
            rig = compiled_parts(make_rig(RigConfig(), dt))
        est = loop.Estimator(p.est.x.copy(), p.est.P.copy(), p.est.par)
        comp = loop.Compensator(p.comp.par, p.comp.state.copy())
        ring = loop.new_ring(2, 1)
        pending = np.zeros(loop.N_PENDING)
        lp.par[loop.P_STEPS] = 1
        loop.begin_first(pending, rig, lp, ring)
        loop.step_to(0, 1, pending, p.drive, est, p.ns, comp, rig, lp, ring, np.zeros(3))
        opensees_run.warm(pending, p.drive, est, p.ns, comp, rig, lp, ring)
        return
    if p.compiled is not None:
        loop.run_steps(0, p.drive, p.est, p.ns, p.comp, p.compiled, lp, ring)
        return
    est = loop.Estimator(p.est.x.copy(), p.est.P.copy(), p.est.par)
    ns = loop.Substructure(p.ns.par, p.ns.state.copy())
    comp = loop.Compensator(p.comp.par, p.comp.state.copy())
    loop.begin_step(0, lp, ring)
    loop.guarded_step(0, 0.0, 0.0, p.drive, est, ns, comp, lp, ring.rows[0], ring, False)  # as python_loop calls it
    loop.end_step(0, lp, ring.rows[0], ring, 0.0, math.nan, math.nan, True)


def python_loop(p: Parts, ring: loop.Ring) -> RigLinkError | None:
    """The skeleton of ``engine.loop.run_steps`` for a rig that lives in
    Python: its read and write in Python around the same compiled
    pieces (``begin_step``, ``guarded_step``, ``end_step``).  A rig
    that cannot be reached any more (``RigLinkError`` from read or
    write) ends the loop at once with END_NETWORK, and is returned; that
    step is not published."""
    rig, lp = p.rig, p.lp
    cap = ring.rows.shape[0]
    truth = getattr(rig, "truth", None)
    saturated = getattr(rig, "saturated", None)
    timed = hasattr(rig, "last_rtt")
    lp.state[loop.L_END] = loop.END_DONE
    k = 0
    while True:
        code = loop.begin_step(k, lp, ring)  # paces without the GIL: the drain runs meanwhile
        if code == loop.BEGIN_END:
            return None
        if code == loop.BEGIN_WAIT:
            time.sleep(0.0005)
            continue
        row = ring.rows[k % cap]
        t0 = time.perf_counter()
        try:
            y, F = rig.read()
            tau_true, k_true = truth() if truth else (math.nan, math.nan)
            sat = bool(saturated()) if saturated else False
            r, done = loop.guarded_step(k, y, F, p.drive, p.est, p.ns, p.comp, lp, row, ring, sat)
            rig.write(r)
        except RigLinkError as exc:
            loop._link_lost(k, lp)
            return exc
        rtt = rig.last_rtt if timed else time.perf_counter() - t0
        if loop.end_step(k, lp, row, ring, rtt, tau_true, k_true, done):
            return None
        k += 1
