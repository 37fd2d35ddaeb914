"""One maRTHS trial in fast mode (as fast as Python steps, not paced): the
benchmark's closed loop, for the bench (bench/bench_marths.py) and the tests.

Each step k, in the engine's order (read -> estimate -> integrate ->
compensate -> write; engine/loop.py):

1. read the measured strokes y_k (``plant.Plant``);
2. estimate: the compensator's estimator on (r_{k-1}, y_k) (the EKFs of
   ``eadc`` and ``coupled``, the RLS of ``rls-fir``), inside its ``command``;
3. integrate: the physical part's restoring force from y_k (``frame.Feedback``:
   (X, theta) by ``geometry.dofs``, rates by backward differences), and the
   numerical substructure one step under the ground
   acceleration of t_{k+1} -> the target (X, theta)_{k+1} -> strokes
   d_{k+1} (``geometry.strokes``);
4. compensate: r_k from d_{k+1}, by the trial's compensator (``COMPENSATORS``):
   ``none`` r = d; ``eadc`` per actuator eq. (19) with tau_i, k_i
   (``engine.compensator.compensate``); ``coupled`` one EKF of the lags and
   the 2 x 2 gain matrix, K_hat^-1 d, then eq. (19) per actuator
   (``coupled``); ``rls-fir`` RoDeAC's FIR adapted by RLS (``rls_fir``);
5. write r_k to the plant, which holds it over dt.

The benchmark's Simulink model labels the substructure's output of step k
with t_k and sends it at once, so its targets trail the engine's by one
sample; J1 here is therefore one sample (0.98 ms) smaller than the same
plant would give in the benchmark's own tool.  The reference structure is
run beside the trial, on the same ground motion, for J7-J10.

This is not a run: no recording, no interlocks, no events; ``run`` steps
the same loop inside a run of the engine (``rig.kind = marths``), and its
signals are this function's to the bit.  The plant may be in another
process, behind OpenFresco's generic TCP protocol (``remote.RemotePlant``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..compensator import compensate
from ..compensator import make as make_compensator
from ..config import EadcCompensator, EstimatorConfig, NoCompensator
from ..estimator import ekf_step, initial_state, make_par
from . import criteria, frame, geometry, plant, reference, rls_fir
from .coupled import CoupledEADC
from .rls_fir import Calibration, RlsFir
from .substructure import Numerical

STROKE = 1.0
"""The compensator's stroke clip, m: none within reach, as the benchmark
clips nothing before the plant (its saturation is judged in volts)."""


def estimator_config(dt: float = plant.DT) -> EstimatorConfig:
    """The EKF per actuator: R the plant's noise variance, k0 = 1 (the
    diagonal DC gains are 0.86 and 0.93), the engine's defaults otherwise."""
    return EstimatorConfig(tau0=0.01, k0=1.0, R=plant.noise_rms(dt) ** 2, P0=(1e-6, 1e-4, 1e-2))


ALPHA = (10.0, 10.0)
"""Eq. (19)'s alpha of each actuator's lead, the paper's 10 for both."""


class Actuator:
    """One actuator's compensator: its EKF (eadc) and its compensate state."""

    def __init__(self, kind: str, dt: float, est: EstimatorConfig, alpha: float = ALPHA[0]):
        cfg = EadcCompensator(alpha=alpha) if kind == "eadc" else NoCompensator()
        self.eadc = kind == "eadc"
        self.par, self.state = make_compensator(cfg, dt, STROKE, est.discretisation)
        self.est_par = make_par(est, dt)
        self.x, self.P = initial_state(est)
        self.r_prev = 0.0

    def command(self, d_next: float, y: float) -> float:
        if self.eadc:
            ekf_step(self.x, self.P, self.est_par, self.r_prev, y, False)
        r, _ = compensate(self.par, self.state, d_next, y, self.x[1], self.x[2], False)
        self.r_prev = r
        return r


class Decentralised:
    """``none`` or ``eadc``: one ``Actuator`` per actuator, each blind to the
    other; ``est`` one EKF setting for both, or one per actuator."""

    def __init__(self, kind: str, dt: float, est: EstimatorConfig | tuple, alpha=ALPHA):
        ests = est if isinstance(est, tuple) else (est,) * len(alpha)
        self.acts = [Actuator(kind, dt, e, a) for e, a in zip(ests, alpha)]

    def command(self, d_next: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array([a.command(d_next[i], y[i]) for i, a in enumerate(self.acts)])

    def estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """(tau_hat, k_hat) (2,), each actuator's; the gain matrix's diagonal is k_hat."""
        return np.array([a.x[1] for a in self.acts]), np.diag([a.x[2] for a in self.acts])


class Coupled(CoupledEADC):
    def estimates(self) -> tuple[np.ndarray, np.ndarray]:
        return self.tau_hat.copy(), self.K_hat.copy()


class Fir(RlsFir):
    def estimates(self) -> tuple[np.ndarray, np.ndarray]:
        return np.full(2, np.nan), np.full((2, 2), np.nan)


COMPENSATORS = ("none", "eadc", "coupled", "rls-fir")
"""The compensators a trial runs (module docstring)."""


def make_controller(compensator: str, dt: float, est: EstimatorConfig, calibration: Calibration | None,
                    alpha=ALPHA):
    """The trial's compensator of both actuators, by name (``COMPENSATORS``);
    ``alpha``: eq. (19)'s alpha of each actuator (the EADCs')."""
    if compensator in ("none", "eadc"):
        return Decentralised(compensator, dt, est, alpha)
    if compensator == "coupled":
        return Coupled(est, dt, STROKE, alpha=alpha)
    if compensator == "rls-fir":
        if calibration is None:
            raise ValueError("compensator 'rls-fir' needs its offline calibration: pass "
                             "calibration=rls_fir.calibrate(trials run with compensator 'none')")
        return Fir(calibration, dt)
    raise ValueError(f"unknown compensator {compensator!r}; choose one of {', '.join(COMPENSATORS)}")


@dataclass
class Result:
    """A trial's signals (``criteria.Trial``) and its estimates: tau_hat (2, n)
    per actuator and the gain matrix K_hat (2, 2, n) (``eadc``: its diagonal
    is each actuator's k_hat; ``coupled``: the EKF's K; NaN for ``rls-fir``).
    ``k_hat`` (2, n) is K_hat's diagonal."""

    trial: criteria.Trial
    tau_hat: np.ndarray
    K_hat: np.ndarray

    @property
    def k_hat(self) -> np.ndarray:
        return np.stack((self.K_hat[0, 0], self.K_hat[1, 1]))


def simulate(xg_dd: np.ndarray, compensator: str = "eadc", seed: int | None = None,
             dt: float = plant.DT, noise_seed: int = 123, with_reference=True,
             ideal: bool = False, calibration: Calibration | None = None, alpha=ALPHA, rig=None,
             est: EstimatorConfig | tuple | None = None) -> Result:
    """One trial on the ground acceleration ``xg_dd`` (m/s^2, sampled at dt):
    ``compensator`` one of ``COMPENSATORS`` (``rls-fir`` with its
    ``calibration``, ``rls_fir.calibrate``), the plant nominal (seed None) or
    ``plant.draw(seed)``; the noise seeded by ``noise_seed`` (the benchmark's
    nominal trial seeds its noise with 123).  ``with_reference``: True to run
    the reference structure for J7-J10, False not to, or its
    ``reference_response`` on the same record, computed once for many trials.
    ``ideal``: perfect actuators (``plant.Ideal``) instead of the plant, the
    criteria's floor (what is left is the models' difference, not tracking).
    ``alpha``: eq. (19)'s alpha of each actuator's lead (``eadc``, ``coupled``).
    ``rig``: a plant with ``plant.Plant``'s interface to use instead, at rest
    (``remote.RemotePlant``, the plant behind a controller over the network);
    ``seed``, ``noise_seed`` and ``ideal`` are then the rig's own business.
    ``est``: the EKF settings (``estimator_config`` by default; ``eadc``:
    also one per actuator, a tuple)."""
    if rig is None:
        rig = plant.Ideal() if ideal else plant.build(seed, noise_seed, dt=dt)
    feedback = frame.Feedback(dt)
    num = Numerical(dt)
    est = estimator_config(dt) if est is None else est
    controller = make_controller(compensator, dt, est, calibration, alpha)
    n = xg_dd.size
    xa_t = np.zeros((2, n))
    xa_m = np.zeros((2, n))
    q_hat = np.zeros((2, n))
    q_num = np.zeros((2, n))
    storeys_num = np.zeros((4, n))
    volts = np.zeros((2, n))
    tau_hat = np.zeros((2, n))
    K_hat = np.zeros((2, 2, n))
    y = rig.measure()
    for k in range(n - 1):
        f, _ = feedback(y)
        target = num.step(xg_dd[k + 1], f)
        d_next = geometry.strokes(target)
        r = controller.command(d_next, y)
        y, volts[:, k] = rig.step(r)
        xa_t[:, k + 1] = d_next
        xa_m[:, k + 1] = y
        q_num[:, k + 1] = target
        q_hat[:, k + 1] = geometry.dofs(y)
        storeys_num[:, k + 1] = reference.storeys(num.u)
        tau_hat[:, k], K_hat[:, :, k] = controller.estimates()
    q_ref = storeys_ref = None
    if with_reference is True:
        with_reference = reference_response(xg_dd, dt)
    if with_reference is not False:
        q_ref, storeys_ref = with_reference
    trial = criteria.Trial(fs=1 / dt, xa_t=xa_t, xa_m=xa_m, q_hat=q_hat, q_num=q_num, volts=volts,
                           q_ref=q_ref, storeys_num=storeys_num, storeys_ref=storeys_ref)
    return Result(trial=trial, tau_hat=tau_hat, K_hat=K_hat)


def calibration_records(records, scales=(0.2, 0.6), seconds: float = 20.0,
                        dt: float = plant.DT) -> list[np.ndarray]:
    """The offline calibration's ground accelerations, as
    ``Offline_calibration.m`` takes them: each of ``records`` (m/s^2, at 1 of
    the record, sampled at dt) at each of ``scales``, its first ``seconds``."""
    n = int(seconds / dt) + 1
    return [scale * xg[:n] for xg in records for scale in scales]


def calibration_trials(records, scales=(0.2, 0.6), seconds: float = 20.0, seeds=(None,),
                       dt: float = plant.DT) -> list[criteria.Trial]:
    """The offline calibration's campaign for ``rls-fir`` (``rls_fir.calibrate``):
    trials without compensation on ``calibration_records``, on the plants of
    ``seeds`` (None: nominal); returns their signals."""
    return [simulate(xg, "none", seed=seed, dt=dt, with_reference=False).trial
            for xg in calibration_records(records, scales, seconds, dt) for seed in seeds]


def benchmark_calibration(dt: float = plant.DT) -> Calibration:
    """RoDeAC's offline calibration (Offline_calibration.m) on the
    benchmark's three records (``signals.records.BENCHMARK_RECORDS``): each
    at 0.2 and 0.6 of its amplitude, its first 20 s, without compensation,
    nominal plant, noise seed 123.  engine/data/marths_rls_fir.npz holds its
    result (``rls_fir.stored_calibration``); tests/test_marths_records.py
    recomputes it."""
    from ..signals.records import BENCHMARK_RECORDS

    records = [ground_motion(name, dt, scale=1.0) for name in BENCHMARK_RECORDS]
    return rls_fir.calibrate(calibration_trials(records, dt=dt))


def reference_response(xg_dd: np.ndarray, dt: float = plant.DT) -> tuple[np.ndarray, np.ndarray]:
    """The reference structure's interface (X, theta) (2, n) and upper storeys
    (4, n) on the ground acceleration ``xg_dd``, sampled as ``simulate``'s signals."""
    ref = reference.Reference(dt)
    n = xg_dd.size
    q_ref = np.zeros((2, n))
    storeys_ref = np.zeros((4, n))
    for k in range(n - 1):
        u = ref.step(xg_dd[k + 1])
        q_ref[:, k + 1] = reference.interface(u)
        storeys_ref[:, k + 1] = reference.storeys(u)
    return q_ref, storeys_ref


def el_centro(path, dt: float = plant.DT, scale: float = 0.4, tail: float = 10.0) -> np.ndarray:
    """The El Centro record; ``ground_motion``."""
    return ground_motion(path, dt, scale, tail)


def ground_motion(path, dt: float = plant.DT, scale: float = 0.4, tail: float | None = None) -> np.ndarray:
    """A record at ``scale`` of its amplitude, on the grid dt, with ``tail`` s
    of rest after it: one of the benchmark's own, embedded, by name
    (``engine.signals.records.BENCHMARK_RECORDS``: el-centro, kobe,
    morgan-hill; they end in their free decay: tail 0 by default, the
    benchmark's ``tend``), or a PEER .AT2 file (``read_at2``: El Centro
    I-ELC180, Kobe NIS000; 10 s of rest by default, about the benchmark's)."""
    from ..signals.records import BENCHMARK_RECORDS, benchmark_record, read_at2, resample

    embedded = str(path) in BENCHMARK_RECORDS
    gm = benchmark_record(str(path)) if embedded else read_at2(path)
    tail = (0.0 if embedded else 10.0) if tail is None else tail
    # the benchmark's tend is the last sample's time: n steps reach it
    n = round(((gm.npts - 1) * gm.dt if embedded else gm.npts * gm.dt) / dt + tail / dt)
    return scale * resample(gm, dt, n)
