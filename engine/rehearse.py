"""Rehearsal: a planned test run on the rig as an earlier recording measured it.

``eadc rehearse RECORDING.mcap --preset case1`` identifies the rig of the
recording (``engine.identify``), puts the identified model in place of the
planned config's rig (``rig.kind = identified``, its noise on y, its
specimen; the planned stroke, interlocks and seeds stay), and runs the
planned test on it headless: how tomorrow's test will behave, before the
rig moves.
"""
from __future__ import annotations

from pathlib import Path

from .config import RunConfig, validate_config
from .identify import Identified, identify
from .presets import apply_layer


def rehearsal_config(planned: RunConfig, identified: Identified) -> RunConfig:
    """The planned config with its rig replaced by the identified one, run fast."""
    # a layer over the planned config: the planned rig's own kind's fields go
    tree = apply_layer(planned.model_dump(mode="json"), {"rig": identified.rig_overrides(), "mode": "fast"})
    return validate_config(tree)


def rehearse(recording: str | Path, planned: RunConfig, out_dir: str | Path | None = None,
             identified: Identified | None = None, data_dirs=None) -> dict:
    """Identify the rig of ``recording`` and run ``planned`` on it.

    Parameters
    ----------
    recording : str or Path
        An earlier run's MCAP file, on the rig the test is planned for.
    planned : RunConfig
        The planned test.
    out_dir : str or Path, optional
        Record the rehearsal there; none: no file.
    identified : Identified, optional
        A model identified already (skips the identification).
    data_dirs : sequence of path-like, optional
        The only folders the planned ``excitation.file`` may name (a
        server's ``--data-dir``, as for a run); none: any file.

    Returns
    -------
    dict
        As ``eadc run --json`` (run_id, recording, state, reason, metrics)
        with ``identified`` (the model, its fit, the recording it came from).
    """
    from .run import Run

    identified = identified or identify(recording)
    cfg = rehearsal_config(planned, identified)
    run = Run(cfg, out_dir=out_dir, record=out_dir is not None, data_dirs=data_dirs)
    status = run.execute()
    return {"run_id": run.id, "recording": status["recording"], "state": status["state"],
            "reason": status["reason"], "metrics": status["metrics"], "identified": identified.as_dict()}
