"""Numba's kernels compiled before the workers start (tests/conftest.py).

``compile_kernels_once`` runs every preset in the controller; the kernels
no preset run reaches are compiled here, in a second process beside it, so
a fresh checkout compiles on both cores at once: the OpenSees split step
(``engine.opensees_run``), the emulator's serving loop and the maRTHS
trial's coupled EKF.  Without this each of them was compiled inside a test,
its server waiting (in a clean clone's CI, about a minute for the OpenSees
family alone).  ``python -m support.kernels`` from tests/ runs it; with
``--all`` the presets' too (the controller's check, after both, that no
cache index lost an entry to the other's save)."""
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


def presets() -> None:
    """A short run of every preset and compensator kind (the controller's share)."""
    from engine.presets import PRESETS, build_config
    from engine.run import Run

    short = ["duration=0.05", "metrics_start=0", "mode=fast"]
    configs = [build_config(p, {}, short) for p in PRESETS]
    configs += [build_config("sim3", {}, [*short, f"compensator.kind={kind}"])
                for kind in ("none", "model-based", "polynomial", "ats")]
    for cfg in configs:
        Run(cfg, out_dir=None, record=False).execute()


def main(everything: bool = False) -> None:
    """The kernels no preset reaches; ``everything``: the presets' too."""
    if everything:
        presets()
    # the ones that share no kernel with the presets first: the controller
    # may have cached the loop's by the time the split step needs them
    marths_trial()
    emulator_serving()
    opensees_split_step()


if __name__ == "__main__":
    import sys

    main(everything="--all" in sys.argv[1:])
