"""The check that an envelope (server.envelope, the compare view's body) is
the one of every recorded step, bucket by bucket: shared by the engine's
envelope tests and the console API's."""
from __future__ import annotations

import numpy as np


def buckets(x: np.ndarray, every: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``x`` over consecutive buckets of ``every`` steps."""
    n = len(x)
    m = -(-n // every)
    grid = np.full(m * every, np.nan)
    grid[:n] = x
    grid = grid.reshape(m, every)
    return np.nanmin(grid, axis=1), np.nanmax(grid, axis=1)


# the envelope's differences of two recorded columns (written here, not imported from server.envelope)
DIFFERENCES = {"error": ("y", "d"), "error_2": ("y_2", "d_2"), "X_error": ("X", "X_target"),
               "theta_error": ("theta", "theta_target")}


def assert_envelope(body: dict, rec, points: int, names: set[str]) -> None:
    """``body`` (an envelope) is ``rec``'s steps in buckets: each bucket's
    min and max, y - d among them (and a recording of two actuators' y_2 -
    d_2, X - X_target, theta - theta_target), never more than ``points``
    values."""
    every = body["every"]
    assert body["n_steps"] == rec.n_steps and body["points"] == points
    assert set(body["signals"]) == names
    np.testing.assert_array_equal(body["t"], rec.signals["t"][::every])
    for name, env in body["signals"].items():
        assert len(env["min"]) + len(env["max"]) <= points, name
        a, b = DIFFERENCES.get(name, (name, None))
        x = rec.signals[a] - rec.signals[b] if b else rec.signals[a]
        lo, hi = buckets(x, every)
        np.testing.assert_array_equal(env["min"], lo, err_msg=name)
        np.testing.assert_array_equal(env["max"], hi, err_msg=name)
        assert max(env["max"]) == x.max(), name           # the run's peak survives any decimation
