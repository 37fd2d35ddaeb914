"""A run's parts, built and checked from its configuration before anything
moves: a bad file or value fails here, leaving no half-started run and no
file.  The rig comes last: a network rig connects here, and is closed again
if the run may not start."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .. import compensator, estimator, loop, opensees_run, safety, stability, substructure
from ..config import ConfigError, OpenSeesSubstructure, RunConfig, SineExcitation
from ..rigs import make_rig
from ..rigs.compiled import parts as compiled_parts
from ..signals import make_excitation


@dataclass
class Parts:
    """Everything a run needs, built and checked before it starts: the rig,
    and the kernels' arrays grouped as the step reads (``engine.loop``)."""

    excitation: object
    structure: object
    rig: object
    compiled: object      # engine.rigs.compiled.RigParts, or None: a rig in Python
    drive: loop.Drive
    est: loop.Estimator
    ns: loop.Substructure
    comp: loop.Compensator
    lp: loop.Loop
    stability: stability.StabilityMonitor | None  # RTHS runs: the live margin
    site: object = None   # engine.opensees.ElementSite: OpenSees integrates the structure
    marths: object = None  # engine.marths.run.Benchmark: two actuators (rig.kind = marths)

    @property
    def simulated(self) -> bool:
        """Whether the rig is simulated (``engine.rigs.Rig``'s ``simulated``)."""
        return rig_simulated(self.rig)

    def close(self) -> None:
        """Free the OpenSees port and release the rig."""
        try:
            if self.site is not None:
                self.site.close()   # the port is free again after the run
        finally:
            close = getattr(self.rig, "close", None)
            if close:
                close()


def rig_simulated(rig) -> bool:
    """A rig's ``simulated`` attribute; a rig without one may be real."""
    return bool(getattr(rig, "simulated", False))


def build(cfg: RunConfig, safety_par: np.ndarray, stop: np.ndarray, rig=None, data_dirs=None) -> Parts:
    """The parts of a run of ``cfg``: ``safety_par`` its interlocks
    (``engine.safety.make_par``), ``stop`` the loop's stop flags, ``rig`` a
    rig to use instead of building one, ``data_dirs`` the only folders
    ``excitation.file`` may name (None: any file)."""
    n = cfg.n_steps
    if cfg.rig.ACTUATORS > 1:
        return build_marths(cfg, safety_par, stop, rig, data_dirs)
    from_opensees = isinstance(cfg.substructure, OpenSeesSubstructure)
    # OpenSees integrates the structure with its own record: the targets
    # it sends are written into the prescribed d as they come (engine.opensees_run)
    exc = make_excitation(cfg.excitation, cfg.dt, n, data_dirs) if not from_opensees \
        else opensees_run.targets(n, cfg.substructure)
    structure = substructure.make_structure(cfg.substructure)
    if structure is not None:
        limit = substructure.stable_dt(structure)
        if cfg.dt >= limit:
            raise ConfigError(f"dt = {cfg.dt} s is too large for central difference on this substructure: "
                              f"it must be below {limit:.3g} s (T_min / pi)", key="dt", value=cfg.dt)
        ns_par, ns_state = substructure.make(structure, cfg.dt)
    else:
        ns_par, ns_state = np.zeros(0), np.zeros(0)
    x0, P0 = estimator.initial_state(cfg.estimator)
    comp_par, comp_state = compensator.make(cfg.compensator, cfg.dt, cfg.rig.stroke, cfg.estimator.discretisation,
                                           cfg.rig.safety.max_r, cfg.rig.safety.max_rate,
                                           cfg.rig.safety.max_error)
    # last: a network rig connects here, and is closed again if it may not start
    rig = rig if rig is not None else make_rig(cfg.rig, cfg.dt)
    try:
        check_start(rig, [safety_par])
    except BaseException:
        rig.close()
        raise
    if cfg.loop_cpu is not None and (not hasattr(os, "sched_setaffinity") or cfg.loop_cpu >= os.cpu_count()):
        rig.close()
        raise ConfigError(f"loop_cpu = {cfg.loop_cpu} is not a CPU of this machine: allowed 0.."
                          f"{os.cpu_count() - 1} (Linux only), or none", key="loop_cpu", value=cfg.loop_cpu)
    site = None
    if from_opensees:
        try:
            site = opensees_run.listen(cfg.substructure, compiled_parts(rig))
        except BaseException:
            rig.close()
            raise
    if isinstance(cfg.excitation, SineExcitation) and hasattr(rig, "set_reference_frequency"):
        rig.set_reference_frequency(cfg.excitation.frequency)
    realtime = cfg.mode == "realtime"
    monitor = stability.StabilityMonitor(structure, cfg.dt) if structure is not None else None
    # a fast run with the stability interlock waits at each evaluation
    # for the margin, so it cannot outrun the interlock (engine.loop)
    gate = monitor is not None and not realtime and cfg.rig.safety.min_stability_margin is not None
    # a rig that may be real gets its safe state paced at dt in every mode
    est = cfg.estimator
    lp = loop.new_loop(cfg.dt, n, realtime, not rig_simulated(rig), cfg.watchdog_consecutive,
                       cfg.watchdog_window, cfg.max_overrun_fraction, safety_par,
                       hold_on_saturation=est.hold_on_saturation, saturation_hold=est.saturation_hold,
                       max_velocity=cfg.rig.max_velocity, margin_gate=gate)._replace(stop=stop)
    return Parts(
        excitation=exc, structure=structure, rig=rig, compiled=compiled_parts(rig),
        drive=loop.Drive(exc.xg_dd if exc.xg_dd is not None else np.zeros(0),
                         exc.d if exc.d is not None else np.zeros(0)),
        est=loop.Estimator(x0, P0, estimator.make_par(cfg.estimator, cfg.dt)),
        ns=loop.Substructure(ns_par, ns_state), comp=loop.Compensator(comp_par, comp_state), lp=lp,
        stability=monitor, site=site)


def build_marths(cfg: RunConfig, safety_par: np.ndarray, stop: np.ndarray, rig=None, data_dirs=None) -> Parts:
    """The parts of a run with the maRTHS benchmark's two actuators
    (``engine.marths.run``): the compiled skeleton's loop and ring, the
    benchmark's plant, substructure and compensators in Python."""
    from ..marths import run as marths_run  # scipy's plant: only for these runs

    n = cfg.n_steps
    # n + 1 samples: the step toward t_k+1 takes the ground acceleration there
    exc = make_excitation(cfg.excitation, cfg.dt, n + 1, data_dirs)
    structure = marths_run.Structure(cfg.dt)
    calibration = marths_run.rls_fir_calibration(cfg, data_dirs)   # a bad file is refused before a connect
    if rig is None and cfg.rig.host is not None:
        warm_before_connecting(cfg, exc.xg_dd, structure, safety_par, calibration)
    # last: a controller connects here, and is closed again if it may not start
    rig = rig if rig is not None else make_rig(cfg.rig, cfg.dt)
    try:
        benchmark = marths_run.Benchmark(cfg, exc.xg_dd, rig, structure, calibration)
        # each actuator's first reading against its own limits (rig.actuators[i].safety)
        check_start(rig, benchmark.limits, benchmark.own)
    except BaseException:
        rig.close()
        raise
    # realtime: the compiled skeleton paces the Python step (one schedule for both actuators);
    # a controller's safe state is paced in fast mode too, as a network rig's
    lp = loop.new_loop(cfg.dt, n, cfg.mode == "realtime", not rig_simulated(rig), cfg.watchdog_consecutive,
                       cfg.watchdog_window, cfg.max_overrun_fraction, safety_par)._replace(stop=stop)
    empty = np.zeros(0)
    return Parts(
        excitation=exc, structure=structure, rig=rig, compiled=None, drive=loop.Drive(exc.xg_dd, empty),
        est=loop.Estimator(np.zeros(3), np.zeros((3, 3)), empty), ns=loop.Substructure(empty, empty),
        comp=loop.Compensator(empty, empty), lp=lp, stability=None, marths=benchmark)


def warm_before_connecting(cfg: RunConfig, xg_dd: np.ndarray, structure, safety_par: np.ndarray,
                           calibration=None) -> None:
    """Load the step's kernels (on a fresh machine: compile them, up to a
    minute) before a controller connects, whose session would otherwise wait
    on them with no command coming: ``Benchmark.warm`` on a two-step run of
    the in-process plant standing in for it (the run's own warm, after the
    connect, then finds them loaded)."""
    from ..marths import run as marths_run

    short = cfg.model_copy(update={"duration": 2 * cfg.dt, "rig": cfg.rig.model_copy(update={"host": None})})
    stand_in = marths_run.Benchmark(short, xg_dd[:3], make_rig(short.rig, cfg.dt), structure, calibration)
    stand_in.warm(loop.new_loop(cfg.dt, 0, False, False, 0, 1, 1.0, safety_par))


def check_start(rig, pars: list[np.ndarray], own: list[set] | None = None) -> None:
    """A rig that reports where it is before the run (``initial_reading``,
    the network rig) must pass the reading interlocks with the command at
    rest (r = 0), or the run does not start: the first command would
    otherwise move it at once by the whole distance.  ``pars``: each
    actuator's interlock parameters, ``own`` the limits it sets itself
    (rig.actuators[i].safety; none: rig.safety's), so a refusal names them."""
    initial = getattr(rig, "initial_reading", None)
    if initial is None:
        return
    ys, Fs = (np.atleast_1d(np.asarray(v, dtype=float)) for v in initial)   # one value per actuator
    for i, (y0, F0) in enumerate(zip(ys, Fs)):
        code, a, b = safety.check_reading(pars[i], float(y0), float(F0), 0.0)
        if code != safety.TRIP_NONE:
            where = safety.trip_section(code, own[i] if own else set(), i)
            text, _ = safety.describe_trip(code, a, b, where)
            which = f" (actuator {i + 1} of {len(ys)})" if len(ys) > 1 else ""
            raise ValueError(f"refusing to start on {getattr(rig, 'description', 'the rig')}{which}: {text} before "
                             "the first step (the test starts from r = 0 m); bring the rig to its zero position, "
                             f"or check its offset and the {where} limits")
