"""Numba's kernels compiled before the workers start (tests/conftest.py).

``compile_kernels_once`` runs every preset in the controller; the kernels
no preset run reaches are compiled here, in a second process beside it, so
a fresh checkout compiles on both cores at once: the OpenSees split step
(``engine.opensees_run``), the emulator's serving loop and the maRTHS
trial's coupled EKF.  Without this each of them was compiled inside a test,
its server waiting (in a clean clone's CI, about a minute for the OpenSees
family alone).  ``python -m support.kernels`` from tests/ runs it."""
from __future__ import annotations

import numpy as np


def opensees_split_step() -> None:
    """``engine.run.steps.warm`` on the parts of an OpenSees run: the split
    step on throwaway copies (its port is opened and closed again)."""
    from engine import loop, safety
    from engine.presets import build_config
    from engine.run.build import build
    from engine.run.steps import warm
    from support.serving import free_port

    cfg = build_config("case1", {}, ["substructure.kind=opensees", f"substructure.port={free_port()}",
                                     "substructure.tangent_stiffness=800e3", "duration=0.05"])
    parts = build(cfg, safety.make_par(cfg.rig, cfg.dt), loop.new_stop())
    try:
        warm(parts, cfg.dt)
    finally:
        parts.close()


def emulator_serving() -> None:
    from engine.emulator import warm_kernel

    warm_kernel()


def marths_trial() -> None:
    from engine.marths import trial

    for compensator in ("eadc", "coupled"):
        trial.simulate(np.zeros(64), compensator, with_reference=False)


def main() -> None:
    # the ones that share no kernel with the presets first: the controller
    # may have cached the loop's by the time the split step needs them
    marths_trial()
    emulator_serving()
    opensees_split_step()


if __name__ == "__main__":
    main()
