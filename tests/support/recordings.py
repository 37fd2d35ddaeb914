"""Real recordings made quickly for the tests of the recordings index and
export: the engine's own ``RecordingWriter``, a preset's real config, a
few hundred steps of made-up but consistent signals."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.presets import build_config
from engine.recording import RecordingWriter
from engine.telemetry import COL, N_FIELDS

T0_NS = 1_767_225_600 * 10**9        # 2026-01-01T00:00:00Z


def write_recording(folder: Path, rec_id: str, preset: str = "sim3", overrides: dict | None = None,
                    start_ns: int = T0_NS, state: str = "completed", metrics: dict | None = None,
                    steps: int = 200, events: int = 1, chunk_steps: int | None = None) -> Path:
    """``folder/<rec_id>.mcap``, closed with ``state`` and ``metrics``
    (default: an NRMS that grows with ``start_ns``)."""
    cfg = build_config(preset, overrides).model_dump(mode="json")
    path = Path(folder) / f"{rec_id}.mcap"
    w = RecordingWriter(path, run_id=rec_id, config=cfg, info={"preset": preset, "rig": cfg["rig"]["kind"],
                                                               "excitation": "sine"},
                        substructure=False, timing=False, start_ns=start_ns)
    rows = np.zeros((steps, N_FIELDS))
    dt = cfg["dt"]
    t = np.arange(steps) * dt
    rows[:, COL["t"]] = t
    rows[:, COL["d"]] = 0.05 * np.sin(2 * np.pi * 2 * t)
    rows[:, COL["y"]] = 0.05 * np.sin(2 * np.pi * 2 * (t - 0.002))
    rows[:, COL["r"]] = rows[:, COL["d"]] * 1.01
    rows[:, COL["tau_hat"]] = 0.025 + 1e-6 * np.arange(steps)
    rows[:, COL["k_hat"]] = 0.97
    rows[:, COL["tau_true"]] = np.nan          # as on a rig whose truth is unknown
    rows[:, COL["innovation"]] = np.random.default_rng(start_ns % 2**32).normal(0, 1e-4, steps)
    step = chunk_steps or steps
    for at in range(0, steps, step):
        w.write_block(rows[at:at + step])
        if at == 0:
            for i in range(events):
                w.write_event(float(t[min(i, steps - 1)]), "start" if i == 0 else "note", f"event {i}",
                              {"i": i}, "info")
        if chunk_steps:
            w.flush()
    w.close(state, None if state == "completed" else f"{state} by the test",
            metrics if metrics is not None else {"nrms_pct": (start_ns - T0_NS) / 1e9 % 97 + 0.5,
                                                  "delay_ms": 2.0, "steps": steps})
    return path
