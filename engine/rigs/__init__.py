"""The experimental testing system (ETS) behind one protocol: ``Rig``.

Each control step k the loop calls ``y_k, F_k = rig.read()`` (the measurement
at t_k; nothing moves) and, later in the step, ``rig.write(r_k)`` (r_k held
for one dt under a zero-order hold, so the next ``read`` is at t_{k+1}).
Saturating r to the stroke is the compensator's job; a rig accepts any finite r.

Simulated rigs (``first-order``, ``servo-hydraulic``, ``benchmark``,
``identified``) are compiled kernels in ``engine.rigs.simulated`` over plain
arrays, so the run loop's compiled kernel can call them directly;
``SimulatedRig`` is the Python owner of those arrays.
``openfresco-tcp`` is a real rig reached over OpenFresco's generic TCP
protocol (``engine.rigs.openfresco``); its ``read`` and ``write`` raise
``RigLinkError`` when the rig cannot be reached any more.  ``make_rig`` is
the one factory from a ``RigConfig``.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..config import RigConfig
from ..noise import new_state
from . import benchmark, first_order, identified, servo_hydraulic, simulated
from .link import RigLinkError
from .servo_hydraulic import equivalent_first_order
from .simulated import (
    BENCHMARK,
    FIRST_ORDER,
    KIND_CODES,
    SERVO_HYDRAULIC,
    SimulatedRig,
    sim_read,
    sim_response,
    sim_truth,
    sim_write,
)

__all__ = [
    "BENCHMARK", "FIRST_ORDER", "SERVO_HYDRAULIC", "Rig", "RigLinkError", "SimulatedRig", "equivalent_first_order",
    "is_simulated", "make_rig", "sim_read", "sim_response", "sim_truth", "sim_write",
]


@runtime_checkable
class Rig(Protocol):
    """What the loop needs from a rig, simulated or real.

    ``read`` and ``write`` of a rig that can lose its link raise
    ``RigLinkError``.  ``engine.run.Run`` also uses, where a rig has them:
    ``description`` (one line for the recording), ``truth()`` (the plant's
    tau and k), ``initial_reading`` ((y, F) before the first step, checked
    against the interlocks before the run starts) and ``last_rtt`` (the
    round trip of the last ``read``, s).

    ``simulated`` (a class attribute) says whether the rig is simulated:
    True for ``SimulatedRig``, False for ``OpenFrescoRig``; a rig without
    it is taken as one that may be real (its safe state is paced at dt, its
    round trip measured).  For a configuration not built yet,
    ``is_simulated`` answers the same.
    """

    def read(self) -> tuple[float, float]:
        """Measured displacement y (m) and specimen force F (N) at the current time."""
        ...

    def write(self, r: float) -> None:
        """Send the command r (m), held for one control period."""
        ...

    def close(self) -> None:
        """Release the rig (connections, files); idempotent."""
        ...


def reports_force(rig: dict) -> bool:
    """Whether a rig (its config section, as JSON) measures a specimen
    force: a first-order plant has no specimen (F = 0 but for noise), an
    identified model only where its specimen has a stiffness or a damping;
    the others (a servo-hydraulic rig's isolator, the benchmark's specimen,
    a real rig's load cell) do."""
    return _REPORTS_FORCE.get(rig.get("kind", "first-order"), lambda rig: True)(rig)


def _identified_reports_force(rig: dict) -> bool:
    model = rig.get("model") or {}
    return bool(model.get("specimen_stiffness") or model.get("specimen_damping"))


# rig kind -> whether a rig of that config measures a force (not listed: it does)
_REPORTS_FORCE = {"first-order": lambda rig: False, "identified": _identified_reports_force}


def is_simulated(cfg: RigConfig | dict) -> bool:
    """Whether ``make_rig`` builds a simulated rig for ``cfg`` (the ``rig``
    section, or its JSON as a stored recording keeps it): the same answer
    as the ``simulated`` attribute of the rig it builds, before any rig is
    built or connected (a plan, a server's permission check, a replay)."""
    kind = cfg.get("kind", "first-order") if isinstance(cfg, dict) else cfg.kind
    # a maRTHS rig with a host is a controller over the network
    host = cfg.get("host") if isinstance(cfg, dict) else getattr(cfg, "host", None)
    return kind in KIND_CODES or (kind in _PYTHON_SIMULATED and host is None)


def make_rig(cfg: RigConfig, dt: float) -> Rig:
    """The rig a configuration names.

    Parameters
    ----------
    cfg : RigConfig
        The ``rig`` section of the run configuration.
    dt : float
        Control period, s.

    Raises
    ------
    ConfigError
        A servo-hydraulic ``kp``, or benchmark parameters, that make the
        simulated loop unstable.
    OSError
        ``openfresco-tcp``: the controller cannot be reached, or it does not
        speak the protocol (``engine.rigs.openfresco.OpenFrescoError``).
    """
    return _BUILDERS.get(cfg.kind, _simulated_rig)(cfg, dt)


def _openfresco_rig(cfg: RigConfig, dt: float) -> Rig:
    from .openfresco import OpenFrescoRig

    return OpenFrescoRig.connect(cfg.host, cfg.port, data_size=cfg.data_size,
                                 connect_timeout=cfg.connect_timeout, step_timeout=cfg.step_timeout,
                                 poll=cfg.poll)


def _servo_hydraulic_text(cfg: RigConfig, block: np.ndarray) -> str:
    servo_hydraulic.check_stable(cfg, block)
    return servo_hydraulic.describe(cfg, block)


def _benchmark_text(cfg: RigConfig, block: np.ndarray) -> str:
    benchmark.check_stable(block)
    return benchmark.describe(cfg, block)


# simulated rig kind -> its check and one line for the recording, from its config and par block
_DESCRIBE = {
    "first-order": lambda cfg, block: first_order.describe(cfg),
    "servo-hydraulic": _servo_hydraulic_text,
    "benchmark": _benchmark_text,
    "identified": lambda cfg, block: identified.describe(cfg),
}


def _simulated_rig(cfg: RigConfig, dt: float) -> Rig:
    kind = KIND_CODES[cfg.kind]
    par = simulated.parameters(cfg, dt)
    text = _DESCRIBE[cfg.kind](cfg, par[simulated.PAR_HEADER:])
    extras = [f"dt = {dt:g} s"]
    if cfg.noise_rms > 0:
        extras.append(f"y noise {cfg.noise_rms:g} m rms")
    if cfg.force_noise_rms > 0:
        extras.append(f"F noise {cfg.force_noise_rms:g} N rms")
    if cfg.quantise:
        extras.append(f"16-bit y over +-{cfg.stroke:g} m")
    extras.append(f"seed {cfg.seed}")
    with np.errstate(over="ignore"):  # the seed hash wraps around in uint64 by design
        rng = new_state(cfg.seed)
    return SimulatedRig(kind, simulated.initial_state(kind), par, rng, f"{text}; {', '.join(extras)}")


def _marths_rig(cfg: RigConfig, dt: float) -> Rig:
    from ..marths.run import MarthsRig  # scipy's plant: only for these runs

    return MarthsRig(cfg, dt)


# rig kind -> the function that builds it (a simulated kind, not listed: ``_simulated_rig``)
_BUILDERS = {"openfresco-tcp": _openfresco_rig, "marths": _marths_rig}
# simulated rigs in Python, not compiled kernels (their kind has no KIND_CODES entry)
_PYTHON_SIMULATED = ("marths",)
