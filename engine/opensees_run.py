"""A run whose numerical substructure is an OpenSees model
(``substructure.kind = "opensees"``): the session between the loop and
OpenSees' genericClient element (``engine.opensees`` speaks the protocol).

One target per analysis step, as a physical test needs: a specimen cannot
be unloaded to try again.  OpenSees' transient analyses send a step as

    Linear + Newmark / CentralDifference:  setTrial(u_n)  get...  getForce  setTrial(u_n+1)  commit
    Linear + AlphaOS:                      setTrial(u_n+1)  get...  getForce  setTrial(u_n+1)  commit
    Newton + Newmark (a linear model):     setTrial(u_n) getForce  setTrial(u_n+1) getForce  setTrial(u_n+1) getForce  commit

so a step's *target* is its trial displacement that differs from the last
target (by more than ``SAME_TARGET_M``), and every getForce is answered
with the force measured at the last target reached.  A second, different
target between two commits is an iteration that moves the specimen back
and forth: the run refuses it and ends in its safe state, naming the
algorithm and integrators to use.

Time.  OpenSees integrates at ``substructure.analysis_dt``; the loop runs at
dt, N = analysis_dt / dt steps per target, its d ramping linearly from the
last target to the new one over them (the rig never jumps).  The step is
split at the reading (``engine.loop.step_to``): after the N steps the loop
begins the next step and reads the rig, and that reading's F answers
getForce, so with N = 1 the loop sees exactly what its own central
difference would (d_k+1 from F_k).  Fast mode waits for each target: a
hybrid simulation without a clock.  In realtime the loop holds its last
command while OpenSees computes the next target; a wait longer than dt/2
re-anchors the schedule and counts as the run's stretch, as any late step
(docs/opensees.md).
"""
from __future__ import annotations

import os
import time
from types import SimpleNamespace

import numpy as np
from numba import njit

from . import loop
from .clock import monotonic
from .netio import TIMED_OUT, quickack, readable, recv_exact, send_all, wait_readable
from .opensees import (COMMIT, DIE, GET_DAMP, GET_FORCE, GET_INITIAL_STIFF, GET_MASS, GET_TANGENT_STIFF,
                       SET_TRIAL, SILENT_ACTIONS, ElementSite, SiteError)

SAME_TARGET_M = 1e-9   # trial displacements closer than this (a nanometre) are the same target
INTEGRATORS = ("algorithm('Linear') with integrator('Newmark', 0.5, 0.25), 'CentralDifference', "
               "'AlphaOS' or 'ExplicitDifference'")


def targets(n_steps: int, cfg) -> SimpleNamespace:
    """The run's excitation stand-in: d filled by the session as targets
    come (``engine.loop.Drive.d``, n_steps + 1 values)."""
    return SimpleNamespace(xg_dd=None, d=np.zeros(n_steps + 1),
                           description=f"targets from an OpenSees genericClient element on "
                                       f"{cfg.host}:{cfg.port}")


def listen(cfg, compiled) -> ElementSite:
    """Open the site's port before anything moves; a rig the compiled loop
    cannot drive is refused (the split step is compiled)."""
    if compiled is None:
        from .config import ConfigError

        raise ConfigError("substructure.kind = opensees needs a rig the compiled loop drives (first-order, "
                          "servo-hydraulic, benchmark, identified or openfresco-tcp)", key="substructure.kind",
                          value="opensees")
    return ElementSite(cfg.host, cfg.port, cfg.n, cfg.timeout)


def _matrix(n: int, dof: int, reaction: int | None, k: float) -> np.ndarray:
    """The specimen's n x n stiffness on (reaction, dof), column-major as
    OpenSees reads it (symmetric, so the order does not show)."""
    K = np.zeros((n, n))
    K[dof, dof] = k
    if reaction is not None:
        K[reaction, reaction] = k
        K[dof, reaction] = K[reaction, dof] = -k
    return K.ravel(order="F")


# serve_frames' parameters (float64 array)
P_N, P_DOF, P_REACTION, P_SUBSTEPS, P_TIMEOUT = 0, 1, 2, 3, 4    # P_REACTION -1: none
# ... and its state (float64 array), read back by serve
S_K, S_ANSWER, S_TARGET, S_STEPS, S_TARGETS, S_FRAMES, S_TIME, S_A, S_B = range(9)
N_SESSION = 9
# how serve_frames ended
OUT_DIE, OUT_STOP, OUT_SILENT, OUT_CLOSED, OUT_ERROR, OUT_ACTION, OUT_NAN, OUT_TWICE, OUT_DURATION, OUT_LOOP = \
    range(10)
_WAKE_S = 0.05   # how often a wait for OpenSees looks at the run's stop flag


@njit(cache=True, nogil=True)
def _move(new, par, sess, pending, drive, est, ns, comp, rig, lp, ring):
    """The N steps of one analysis step, d ramping from the last target to
    ``new`` (or holding it).  Returns False when the run cannot take them
    (its duration is over, or the loop ended: sess[S_ANSWER])."""
    n_sub = int(par[P_SUBSTEPS])
    k = int(sess[S_K])
    d = drive.d
    if k + n_sub > d.shape[0] - 1:
        return False
    target = sess[S_TARGET]
    for j in range(1, n_sub + 1):
        d[k + j] = target + (new - target) * j / n_sub
    k, answer = loop.step_to(k, k + n_sub, pending, drive, est, ns, comp, rig, lp, ring)
    sess[S_K] = k
    sess[S_ANSWER] = answer
    sess[S_TARGET] = new
    return answer == loop.STEP_PENDING


@njit(cache=True, nogil=True)
def serve_frames(fd, par, stiff, frame, reply, pending, sess, drive, est, ns, comp, rig, lp, ring):
    """The session after the handshake, entirely in compiled code without
    the GIL: read each frame, move the rig for a step's target
    (``_move``), answer the get actions; returns an OUT_* code (the values
    it names in sess[S_A], sess[S_B]).  ``frame`` and ``reply`` are
    dataSize float64 each; step k has begun (``loop.begin_first``)."""
    n = int(par[P_N])
    dof = int(par[P_DOF])
    reaction = int(par[P_REACTION])
    nbytes = 8 * frame.shape[0]
    in_step = 0
    while True:
        # the next frame; the stop flag is looked at while OpenSees is silent
        silent_until = monotonic() + par[P_TIMEOUT]
        while not readable(fd):
            if lp.stop[0] != 0:
                return OUT_STOP
            now = monotonic()
            if now >= silent_until:
                return OUT_SILENT
            wait_readable(fd, min(now + _WAKE_S, silent_until))
        got = recv_exact(fd, frame.ctypes.data, nbytes, silent_until, 0)
        quickack(fd)
        if got != nbytes:
            if got <= -TIMED_OUT // 2:
                return OUT_SILENT
            if got < 0:
                sess[S_A] = -got
                return OUT_ERROR
            return OUT_CLOSED
        sess[S_FRAMES] += 1
        code = frame[0]
        action = int(code) if np.isfinite(code) and abs(code) < 1e6 else -1
        if action == SET_TRIAL:
            for i in range(3 * n + 2):
                if not np.isfinite(frame[1 + i]):
                    return OUT_NAN
            new = frame[1 + dof] - (frame[1 + reaction] if reaction >= 0 else 0.0)
            sess[S_TIME] = frame[1 + 3 * n]
            if abs(new - sess[S_TARGET]) <= SAME_TARGET_M:
                continue          # the target reached already (a predictor, a repeat)
            if in_step >= 1:
                sess[S_A] = sess[S_TARGET]
                sess[S_B] = new
                return OUT_TWICE
            if not _move(new, par, sess, pending, drive, est, ns, comp, rig, lp, ring):
                return OUT_LOOP if sess[S_ANSWER] != loop.STEP_PENDING else OUT_DURATION
            in_step += 1
            sess[S_TARGETS] += 1
        elif action == COMMIT:
            # a step whose target is the last one still takes its time: hold
            if in_step == 0 and not _move(sess[S_TARGET], par, sess, pending, drive, est, ns, comp, rig, lp, ring):
                return OUT_LOOP if sess[S_ANSWER] != loop.STEP_PENDING else OUT_DURATION
            sess[S_STEPS] += 1
            in_step = 0
        elif action == DIE:
            return OUT_DIE
        elif action in (GET_FORCE, GET_TANGENT_STIFF, GET_INITIAL_STIFF, GET_DAMP, GET_MASS):
            reply[:] = 0.0
            if action == GET_FORCE:
                reply[dof] = pending[1]          # the force measured at the last target reached
                if reaction >= 0:
                    reply[reaction] = -pending[1]
            elif action != GET_DAMP and action != GET_MASS:
                reply[:n * n] = stiff
            sent = send_all(fd, reply.ctypes.data, nbytes, monotonic() + par[P_TIMEOUT], 0)
            if sent != nbytes:
                if sent <= -TIMED_OUT // 2:
                    return OUT_SILENT     # OpenSees stopped reading
                sess[S_A] = -sent
                return OUT_ERROR
        elif not _silent(action):
            sess[S_A] = code
            return OUT_ACTION


@njit(cache=True, nogil=True)
def _silent(action):
    for a in SILENT_ACTIONS:
        if action == a:
            return True
    return False


def warm(pending, drive, est, ns, comp, rig, lp, ring) -> None:
    """Compile (or load) ``serve_frames`` before the client connects, so
    OpenSees' first frame is not answered late: on no socket (fd -1, an
    error at once) and the caller's throwaway copies."""
    frame = np.zeros(8)
    serve_frames(-1, np.array([2.0, 1.0, 0.0, 1.0, 1.0]), np.zeros(4), frame, frame.copy(), pending,
                 np.zeros(N_SESSION), drive, est, ns, comp, rig, lp, ring)


# the stop flag's request as the cause of the safe state (engine.loop.begin_step's)
_CAUSE = {loop.STOP_REQUEST: loop.END_STOP, loop.STOP_EMERGENCY: loop.END_EMERGENCY,
          loop.STOP_WRITE_ERROR: loop.END_WRITE_ERROR, loop.STOP_SUBSTRUCTURE: loop.END_SUBSTRUCTURE}


def serve(p, ring, stop: np.ndarray, abort, s_cfg) -> dict:
    """The whole session, in the loop's thread: wait for the client and
    check its handshake (Python, once), then ``serve_frames``.  When
    OpenSees cannot go on, ``abort(reason)`` asks the run for its safe
    state, which then runs to its end here with the last target held.
    ``s_cfg``: the run's ``substructure`` section.  Returns the session's
    counts (analysis steps, targets, frames, the last OpenSees time)."""
    site, lp = p.site, p.lp
    ls = lp.state
    stopped = lambda: stop[0] != 0  # noqa: E731
    sess = np.zeros(N_SESSION)
    try:
        connected = site.accept(stopped, s_cfg.connect_timeout)
    except SiteError as exc:
        abort(str(exc))
        ls[loop.L_END] = loop.END_SUBSTRUCTURE
        return _counts(sess)
    if not connected:
        ls[loop.L_END] = loop.END_EMERGENCY if stop[0] == loop.STOP_EMERGENCY else loop.END_STOP
        return _counts(sess)
    n = s_cfg.n
    reaction = -1 if s_cfg.reaction_dof is None else s_cfg.reaction_dof
    par = np.array([n, s_cfg.dof, reaction, s_cfg.substeps(lp.par[loop.P_DT]), s_cfg.timeout], dtype=float)
    stiff = _matrix(n, s_cfg.dof, s_cfg.reaction_dof, s_cfg.tangent_stiffness)
    frame, reply = np.zeros(site.data_size), np.zeros(site.data_size)
    pending = np.zeros(loop.N_PENDING)
    loop.start_clock(lp, time.monotonic())
    sess[S_ANSWER] = loop.begin_first(pending, p.compiled, lp, ring)
    try:
        out = OUT_LOOP
        if sess[S_ANSWER] == loop.STEP_PENDING:
            out = serve_frames(site.fileno(), par, stiff, frame, reply, pending, sess, p.drive, p.est, p.ns,
                               p.comp, p.compiled, lp, ring)
        reason = _reason(out, sess, s_cfg, lp.par[loop.P_DT], site)
        if reason is not None:
            abort(reason)
        if sess[S_ANSWER] == loop.STEP_PENDING and stop[0] != 0:
            # the safe state begins at the step that has no target, and runs out here
            loop.enter_safe_state(int(sess[S_K]), _CAUSE.get(int(stop[0]), loop.END_SUBSTRUCTURE), lp, ring)
            while sess[S_ANSWER] == loop.STEP_PENDING:
                k, answer = loop.step_to(int(sess[S_K]), int(sess[S_K]) + 1, pending, p.drive, p.est, p.ns,
                                         p.comp, p.compiled, lp, ring)
                sess[S_K], sess[S_ANSWER] = k, answer
    finally:
        site.close()
    return _counts(sess)


def _reason(out: int, sess: np.ndarray, s_cfg, dt: float, site) -> str | None:
    """Why the session ended, where the run cannot go on (None: OpenSees
    sent DIE, an operator stopped the run, or the loop ended on its own)."""
    if out in (OUT_DIE, OUT_STOP, OUT_LOOP):
        return None
    if out == OUT_SILENT:
        return (f"OpenSees was silent for {s_cfg.timeout:g} s (substructure.timeout): the analysis stalled, or the "
                "script stopped without wipe()")
    if out == OUT_CLOSED:
        return "OpenSees closed the connection before DIE (the script ended without wipe(), or it crashed)"
    if out == OUT_ERROR:
        return f"the OpenSees connection failed ({os.strerror(int(sess[S_A]))})"
    if out == OUT_ACTION:
        return (f"OpenSees sent a frame with the unknown action {float(sess[S_A])!r}: not a genericClient element, or "
                "the stream lost its framing")
    if out == OUT_NAN:
        return "OpenSees sent a trial response that is not finite (NaN or infinity): the analysis diverged"
    if out == OUT_TWICE:
        return (f"OpenSees moved the target twice in one analysis step ({sess[S_A]:.6g} m, then {sess[S_B]:.6g} m "
                f"before commitState): an iterative algorithm would move the specimen back and forth; use "
                f"{INTEGRATORS}")
    if out == OUT_DURATION:
        return (f"the run's duration is over before OpenSees ended the analysis (at OpenSees time "
                f"{sess[S_TIME]:g} s); raise duration")
    return f"the OpenSees session ended unexpectedly (code {out})"


def _counts(sess: np.ndarray) -> dict:
    return {"analysis_steps": int(sess[S_STEPS]), "targets": int(sess[S_TARGETS]),
            "frames": int(sess[S_FRAMES]), "opensees_time_s": float(sess[S_TIME])}
