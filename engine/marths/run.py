"""A run with the maRTHS benchmark's two actuators (``rig.kind = marths``):
the rig, the parts and the step, inside the engine's run (``engine.run``:
its thread, ring, drain, recording, events and end).

Step k is ``trial.simulate``'s (read -> estimate -> integrate -> compensate
-> write), with the interlocks of ``engine.loop.guarded_step`` on each
actuator:

    read        y_k (both strokes) from the plant; F_k, each actuator's
                force: the frame's restoring force at (X, theta_1) from the
                measured DOFs, shared by the coupler (J^T F = f)
    check       each actuator's reading (engine.safety.check_reading)
    estimate    the compensator's EKFs on (r_{k-1}, y_k)
    integrate   the 29-DOF substructure one Newmark step under xg_dd(t_k+1)
                and f -> the target (X, theta)_{k+1} -> strokes d_{k+1}
    compensate  r_k: none (r = d), eadc (eq. (19) per actuator) or coupled
                (K_hat^-1 d, then eq. (19) per actuator)
    check       each actuator's command (engine.safety.check_command)
    write       r_k to the plant, held over [t_k, t_k+1)

The skeleton around it is the engine's, compiled (``loop.begin_step``,
``loop.end_step``: stop requests, the ring's room, overruns, the row
published), called from a Python loop as ``engine.run.steps.python_loop``.
The actuators share one safe state: a trip of either, or a stop, holds both
commands and ramps both to rest on one schedule, planned for the actuator
farthest from rest (``loop.state[L_R_PREV]`` holds its command, which the
compiled planners read), so the other ramps more slowly and both arrive at
the same step.

Rows are ``telemetry.N_FIELDS_WIDE`` wide: actuator 1 in the usual columns
(d, r, y, F, tau_hat, k_hat), actuator 2 and the DOFs X, theta after them.
The benchmark's criteria J1-J10, the synchronisation figures and the
realizable verdict are the run's metrics (``metrics``), over the test's
steps, with the reference structure run on the same record afterwards.
"""
from __future__ import annotations

import math
import time
from copy import deepcopy

import numpy as np

from .. import loop, safety
from ..config import RunConfig
from ..rigs.link import RigLinkError
from ..telemetry import COL, N_FIELDS_WIDE
from . import calibration, criteria, frame, geometry, plant, reference, rls_fir, trial
from .substructure import Numerical

ACTUATORS = 2
_NAN_COLUMNS = [COL[c] for c in ("P_y", "P_tau", "P_k", "innovation", "tau_true", "k_true", "a0", "a1", "a2",
                                 "tau_c", "k_c", "a_abs", "x_top")]
_A1 = [COL[c] for c in ("d", "r", "y", "F", "tau_hat", "k_hat")]
_A2 = [COL[c] for c in ("d_2", "r_2", "y_2", "F_2", "tau_hat_2", "k_hat_2")]
_DOFS = [COL[c] for c in ("X_target", "theta_target", "X", "theta")]
_T, _XG_DD, _GUARDS = COL["t"], COL["xg_dd"], COL["guards"]
SYNC_SECONDS = 1.0   # the live sync's window, s


class MarthsRig:
    """The benchmark's two actuators as a run's rig (``engine.rigs.make_rig``):
    two strokes read, two commands written.  Simulated in process, or
    (``rig.host``) a controller over OpenFresco's generic TCP protocol with
    vectors (``remote.RemotePlant``), which connects here; its forces are
    the measured ones (F, checked by the interlocks)."""

    actuators = ACTUATORS

    def __init__(self, cfg, dt: float):
        self.simulated = cfg.host is None
        if self.simulated:
            self.plant = plant.build(cfg.seed, cfg.noise_seed, cfg.clip, dt)
            self.description = (f"maRTHS benchmark plant ({plant.describe(cfg.seed, cfg.noise_seed, cfg.clip)}): "
                                "2 actuators through a coupler on a one-storey frame")
        else:
            from .remote import RemotePlant

            self.plant = RemotePlant.connect(cfg.host, cfg.port, connect_timeout=cfg.connect_timeout,
                                             step_timeout=cfg.step_timeout)
            self.description = f"the maRTHS benchmark's controller: {self.plant.description}"

    @property
    def initial_reading(self) -> tuple[np.ndarray, np.ndarray] | None:
        """A controller's strokes and forces before the first step (None in process)."""
        return None if self.simulated else self.plant.rig.initial_reading

    @property
    def last_rtt(self) -> float | None:
        """A controller's last round trip, s (None in process)."""
        return None if self.simulated else self.plant.rig.last_rtt

    def close(self) -> None:
        """End a controller's session (nothing to release in process)."""
        if not self.simulated:
            self.plant.close()


class Structure:
    """The 29-DOF numerical substructure, as ``Parts.structure``."""

    description = ("maRTHS numerical substructure: 29 DOFs (the 3-storey 4-bay frame minus the physical "
                   "frame's partition), Newmark average acceleration")

    def __init__(self, dt: float):
        self.numerical = Numerical(dt)


def rls_fir_calibration(cfg: RunConfig, data_dirs=None) -> rls_fir.Calibration | None:
    """The calibration file a run of the RLS-FIR names in
    ``compensator.calibration`` (``eadc calibrate``'s, read under a
    server's ``data_dirs``); None where it names none (the RLS-FIR then
    starts from the benchmark's own) or for another compensator."""
    own = getattr(cfg.compensator, "calibration", None)
    return None if own is None else calibration.read(own, cfg.dt, data_dirs)


class Benchmark:
    """The maRTHS parts of a run (``Parts.marths``) and what the step keeps:
    the commands, the safe state's holds, and the test's signals for the
    criteria."""

    def __init__(self, cfg: RunConfig, xg_dd: np.ndarray, rig: MarthsRig, structure: Structure,
                 calibration: rls_fir.Calibration | None = None):
        dt, n = cfg.dt, cfg.n_steps
        self.dt = dt
        self.xg = xg_dd               # n + 1 samples: the step toward t_k+1 takes xg_dd(t_k+1)
        self.plant = rig.plant
        self.remote = not rig.simulated    # F: the controller's measured forces
        self.feedback = frame.Feedback(dt)
        self.measured_feedback = cfg.rig.feedback == "measured"
        self.num = structure.numerical
        alpha = cfg.rig.alphas(cfg) if hasattr(cfg.compensator, "alpha") else trial.ALPHA
        kind = cfg.compensator.kind
        if kind == "rls-fir" and calibration is None:
            calibration = rls_fir.stored_calibration()
        est = cfg.rig.estimators(cfg) if kind == "eadc" else cfg.estimator   # eadc: each actuator's own EKF
        self.controller = trial.make_controller(kind, dt, est, calibration, alpha)
        self.rest = cfg.rig.safety.rest_position
        # each actuator's interlocks: rig.safety with its own limits (rig.actuators[i].safety)
        self.limits = [safety.make_par(cfg.rig.actuator_rig(i), dt) for i in range(ACTUATORS)]
        self.own = [set(cfg.rig.own_limits(i)) for i in range(ACTUATORS)]
        self.trip_where = "rig.safety"   # the section of the limit a trip passed
        self.n_test = n                   # the test's steps (fewer once a safe state began: _safe)
        self.sync_window = max(2, round(SYNC_SECONDS / dt))
        self._sync_end, self._sync = -1, {}
        self.r_prev = np.zeros(ACTUATORS)
        self.hold = np.zeros(ACTUATORS)
        self.plan_k0 = -1.0
        self.y = np.zeros(ACTUATORS)
        self.d = np.zeros(ACTUATORS)          # the targets for t_k
        self.q_target = np.zeros(2)
        # the test's signals, sampled as trial.simulate's (criteria.Trial)
        self.xa_t = np.zeros((2, n + 1))
        self.xa_m = np.zeros((2, n + 1))
        self.q_hat = np.zeros((2, n + 1))
        self.q_num = np.zeros((2, n + 1))
        self.storeys = np.zeros((4, n + 1))
        self.volts = np.zeros((2, n + 1))

    def warm(self, lp: loop.Loop) -> None:
        """Load every kernel a step calls (the skeleton's, the interlocks',
        the compensator's, a trip's and the safe state's) before the clock
        starts: a kernel first called in the test would be loaded, or on a
        fresh machine compiled, inside a step, seconds late.  ``lp`` is a
        throwaway loop of zero steps; the step runs on a copy of the parts."""
        ring = loop.new_ring(2, 1, width=N_FIELDS_WIDE)
        # the copy's signals are three samples long (the run's are the whole
        # test's: hundreds of MB for an hour), and a controller is stood in
        # for by the nominal plant: nothing reaches it
        stand_in = {id(a): np.zeros(a.shape[:-1] + (3,))
                    for a in (self.xa_t, self.xa_m, self.q_hat, self.q_num, self.storeys, self.volts)}
        stand_in[id(self.xg)] = self.xg[:3].copy()
        if self.remote:
            stand_in[id(self.plant)] = plant.build(None, None)
        copy = deepcopy(self, stand_in)
        copy.remote = False
        loop.begin_step(0, lp, ring)
        r, _ = copy.step(0, lp, ring.rows[0], ring)
        copy.wrote(0, r, False)
        loop.end_step(0, lp, ring.rows[0], ring, 0.0, math.nan, math.nan, True)
        copy._check(1, [(safety.TRIP_Y, 1.0, 0.5)], lp, ring)   # a trip, then the safe state's step
        copy._safe(1, lp, ring.rows[1], ring, copy.y, np.zeros(ACTUATORS))

    # --- one step ------------------------------------------------------------
    def read(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """y_k, each actuator's force F_k, and the DOFs' restoring force f."""
        if k == 0:
            self.y = self.plant.measure()
        # the substructure takes the frame's restoring force at its three
        # interface DOFs from the measured strokes (the benchmark's feedback,
        # physicalFrame_feedbackForce.m; rig.feedback = model); a controller's
        # F are its measured ones
        f, F = self.feedback(self.y)
        if self.remote:
            F = self.plant.forces
        if self.measured_feedback:   # rig.feedback = measured: X and theta_1 from the load cells, J^T F
            f = np.r_[geometry.dof_forces(F), f[2]]
        return self.y, F, f

    def step(self, k: int, lp: loop.Loop, row: np.ndarray, ring: loop.Ring) -> tuple[np.ndarray, bool]:
        """Step k between read and write, interlocks included; returns
        (r_k, done): done once the safe state has brought both to rest."""
        ls, sp = lp.state, self.limits
        y, F, f = self.read(k)
        if ls[loop.L_SAFE] == 0:
            tripped = self._check(k, [safety.check_reading(sp[i], y[i], F[i], self.r_prev[i])
                                      for i in range(ACTUATORS)], lp, ring)
            if not tripped:
                target = self.num.step(self.xg[k + 1], f)
                d_next = geometry.strokes(target)
                r = self.controller.command(d_next, y)
                tripped = self._check(k, [safety.check_command(sp[i], r[i], self.r_prev[i], self.dt)
                                          for i in range(ACTUATORS)], lp, ring)
                if not tripped:
                    self._publish(k, row, y, F, r, self.xg[k])
                    self.xa_t[:, k + 1] = d_next
                    self.q_num[:, k + 1] = target
                    self.storeys[:, k + 1] = reference.storeys(self.num.u)
                    self.d, self.q_target = d_next, target
                    self._sent(r, lp)
                    return r, False
        return self._safe(k, lp, row, ring, y, F)

    def wrote(self, k: int, r: np.ndarray, safe: bool) -> None:
        """r_k held over one dt: the plant moves to t_k+1 (the write)."""
        self.y, v = self.plant.step(r)
        if not safe:
            self.volts[:, k] = v
            self.xa_m[:, k + 1] = self.y
            self.q_hat[:, k + 1] = geometry.dofs(self.y)

    def _check(self, k, results, lp, ring) -> bool:
        """The first actuator's trip of ``results`` (code, a, b), as
        ``guarded_step`` records one; the tripped command is never sent."""
        for i, (code, a, b) in enumerate(results):
            if code != safety.TRIP_NONE:
                self.trip_where = safety.trip_section(code, self.own[i], i)   # before the event: the drain names it
                loop._event(ring, k, loop.EV_TRIP + code, a, b)
                loop._event(ring, k, loop.EV_ACTUATOR, i + 1, ACTUATORS)
                ls = lp.state
                ls[loop.L_TRIP], ls[loop.L_TRIP_A], ls[loop.L_TRIP_B] = code, a, b
                loop.enter_safe_state(k, loop.END_TRIP, lp, ring)
                return True
        return False

    def _sent(self, r: np.ndarray, lp: loop.Loop) -> None:
        self.r_prev = np.array(r, dtype=float)
        # the compiled planners (a stop's safe state, an emergency's re-plan)
        # read one command: the one farthest from rest, so the ramp is long enough for both
        far = int(np.argmax(np.abs(self.r_prev - self.rest)))
        lp.state[loop.L_R_PREV] = self.r_prev[far]

    def _safe(self, k, lp, row, ring, y, F) -> tuple[np.ndarray, bool]:
        ls = lp.state
        if ls[loop.L_PLAN_K0] != self.plan_k0:   # a new plan: a stop, a trip, an emergency stop
            self.plan_k0 = ls[loop.L_PLAN_K0]
            self.hold = self.r_prev.copy()
        self.n_test = min(self.n_test, int(ls[loop.L_SAFE_K0]))
        j = k - ls[loop.L_PLAN_K0]
        out = [safety.safe_command(lp.safety, j, self.hold[i], ls[loop.L_RAMP], ls[loop.L_HOLD_N])
               for i in range(ACTUATORS)]
        r = np.array([c for c, _ in out])
        done = all(d for _, d in out)
        self._publish(k, row, y, F, r, math.nan)
        row[_A1[0]] = row[_A2[0]] = row[_DOFS[0]] = row[_DOFS[1]] = math.nan   # no target: the test is over
        self._sent(r, lp)
        if done:
            loop._event(ring, k, loop.EV_SAFE_DONE, r[0], y[0])
        return r, done

    def _publish(self, k, row, y, F, r, xg) -> None:
        tau, K = self.controller.estimates()
        row[_T] = k * self.dt
        row[_XG_DD] = xg
        row[_NAN_COLUMNS] = math.nan
        row[_GUARDS] = 0.0
        row[_A1] = (self.d[0], r[0], y[0], F[0], tau[0], K[0, 0])
        row[_A2] = (self.d[1], r[1], y[1], F[1], tau[1], K[1, 1])
        q = geometry.dofs(y)
        row[_DOFS] = (self.q_target[0], self.q_target[1], q[0], q[1])

    # --- live ------------------------------------------------------------------
    def live_sync(self, steps: int) -> dict:
        """The synchronisation of the last ``SYNC_SECONDS`` of the test,
        for the latest values (the drain's thread; the loop has written
        these samples before it published their rows): ``sync``, actuator
        2's delay to its target minus actuator 1's (criteria.sync's, in
        samples), ``delay_1`` / ``delay_2`` each actuator's (samples), and
        ``sync_t``, the time the window ends, s.  Recomputed once per
        window; the safe state's steps are not the test's."""
        window = self.sync_window
        # windows of rows 1.. (xa_*[:, k] is row k's d_k and y_k from k = 1) that the drain has
        end = (min(steps, self.n_test) - 1) // window * window
        if end < window:
            return {}
        if end != self._sync_end:
            w = slice(end - window + 1, end + 1)
            if not np.all(np.isfinite(self.xa_m[:, w])):   # a non-finite reading: no delay to find
                return self._sync
            delays = [criteria.finddelay(self.xa_t[i, w], self.xa_m[i, w]) for i in range(ACTUATORS)]
            self._sync = {"sync": delays[1] - delays[0], "delay_1": delays[0], "delay_2": delays[1],
                          "sync_t": end * self.dt}
            self._sync_end = end
        return self._sync

    # --- the end ---------------------------------------------------------------
    def metrics(self, generic: dict, n_test: int) -> dict:
        """The run's metrics: ``generic`` (``engine.metrics``' on the usual
        columns, actuator 1's) without the one-actuator substructure's
        (base acceleration, isolator displacement), and the benchmark's
        criteria over the test's ``n_test`` steps (the safe state's
        excluded, and a non-finite reading's on): J1-J10 per actuator or DOF, ``sync`` and the DOFs' delays
        (samples), the largest command in volts and ``realizable`` (1 when
        no command passed 3.8 V, else 0).  Keys as the bench prints them:
        J1_1 and J1_2 (actuators, s), J5_X and J5_theta (DOFs, %), J8_x2 ...
        (the upper storeys, %)."""
        out = {k: v for k, v in generic.items() if k not in _ONE_ACTUATOR_METRICS}
        m = n_test + 1
        # a non-finite reading (what tripped the interlock) ends the criteria's samples before it
        bad = ~np.all(np.isfinite(self.xa_m[:, :m]), axis=0)
        if bad.any():
            m = int(np.argmax(bad))
        if m < 3:
            return out
        xg = self.xg[:m]
        q_ref, storeys_ref = trial.reference_response(xg, self.dt)
        t = criteria.Trial(fs=1 / self.dt, xa_t=self.xa_t[:, :m], xa_m=self.xa_m[:, :m],
                           q_hat=self.q_hat[:, :m], q_num=self.q_num[:, :m], volts=self.volts[:, :m],
                           q_ref=q_ref, storeys_num=self.storeys[:, :m], storeys_ref=storeys_ref)
        for name, values in criteria.evaluate(t).items():
            for part, v in zip(("X", "theta") if name in _DOF_CRITERIA else _PARTS[len(values)], values):
                out[f"{name}_{part}" if part else name] = float(v)
        out["max_volts"] = float(np.max(np.abs(self.volts[:, :m])))
        out["realizable"] = 0.0 if criteria.saturated(self.volts[:, :m]) else 1.0
        return out


_PARTS = {1: ("",), 2: ("1", "2"), 4: ("x2", "theta2", "x3", "theta3")}
_ONE_ACTUATOR_METRICS = ("peak_base_acceleration", "peak_isolator_displacement")
_DOF_CRITERIA = ("J5", "J6", "J7", "J9", "dof_delay")


def steps(p, ring: loop.Ring) -> RigLinkError | None:
    """The run's loop: ``engine.run.steps.python_loop``'s skeleton around
    the maRTHS step and the plant's write.  A controller that cannot be
    reached any more ends the loop at once (END_NETWORK), returned as
    python_loop returns it; that step is not published."""
    b, lp = p.marths, p.lp
    cap = ring.rows.shape[0]
    lp.state[loop.L_END] = loop.END_DONE
    k = 0
    while True:
        code = loop.begin_step(k, lp, ring)
        if code == loop.BEGIN_END:
            return None
        if code == loop.BEGIN_WAIT:
            time.sleep(0.0005)
            continue
        row = ring.rows[k % cap]
        t0 = time.perf_counter()
        try:
            r, done = b.step(k, lp, row, ring)
            b.wrote(k, r, lp.state[loop.L_SAFE] != 0)   # set once, by this step or before it
        except RigLinkError as exc:
            loop._link_lost(k, lp)
            return exc
        # rtt: a controller's round trip; in process the step's own time (read to write)
        rtt = p.rig.last_rtt if b.remote else time.perf_counter() - t0
        if loop.end_step(k, lp, row, ring, rtt, math.nan, math.nan, done):
            return None
        k += 1
