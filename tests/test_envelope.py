"""The compare view's envelope is read chunk by chunk
(``engine.recording.load(path, steps=...)``): on a recording of many
chunks, intact or cut, each bucket's min and max are those of the steps
that ``load`` reads whole, buckets that straddle two chunks included."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from mcap.reader import make_reader

from engine.presets import build_config
from engine.recording import RecordingWarning, load
from engine.run import Run
from server.envelope import envelope
from support.envelope import assert_envelope

ONE_ACTUATOR = {"tau_hat", "k_hat", "tau_true", "k_true", "d", "r", "y", "error", "F"}
# a recording of two actuators adds actuator 2's and the DOFs' (no true values: its plant has none)
TWO_ACTUATORS = {"tau_hat", "k_hat", "d", "r", "y", "error", "F",
                 "tau_hat_2", "k_hat_2", "d_2", "r_2", "y_2", "error_2", "F_2",
                 "X_target", "theta_target", "X", "theta", "X_error", "theta_error"}


@pytest.fixture(scope="module")
def case1(tmp_path_factory):
    """case1 for 5 s: 50,000 steps in chunks of about 10,000."""
    folder = tmp_path_factory.mktemp("envelope")
    Run(build_config("case1", sets=["duration=5"]), out_dir=folder, run_id="case1").execute()
    path = folder / "case1.mcap"
    with path.open("rb") as f:
        chunks = len(make_reader(f).get_summary().chunk_indexes)
    assert chunks >= 4, f"{chunks} chunks: the test needs buckets that straddle chunks"
    return path


def _assert_envelope_of(path, rec, points):
    body = envelope(path, points)
    assert body["metrics"] == rec.metrics
    assert_envelope(body, rec, points, ONE_ACTUATOR)     # a one-actuator recording: nothing of actuator 2


@pytest.mark.parametrize("points", [2, 202, 2000, 20000])
def test_the_envelope_of_many_chunks_is_the_one_of_every_step(case1, points):
    _assert_envelope_of(case1, load(case1), points)


def test_the_envelope_of_a_cut_file_is_the_one_of_its_whole_chunks(case1, tmp_path):
    data = case1.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        rec = load(cut)
        assert 0 < rec.n_steps < 50_000
        _assert_envelope_of(cut, rec, 500)


def test_load_hands_every_step_to_the_callback_once_and_keeps_none(case1):
    whole = load(case1)
    seen = []
    rec = load(case1, steps=lambda first, cols: seen.append((first, cols["y"].copy())))
    firsts = [first for first, _ in seen]
    assert firsts[0] == 0 and len(seen) > 1
    assert all(a + len(y) == b for (a, y), b in zip(seen, firsts[1:]))            # consecutive, no gap
    np.testing.assert_array_equal(np.concatenate([y for _, y in seen]), whole.signals["y"])
    assert rec.n_steps == whole.n_steps and len(rec.signals["y"]) == 0 and rec.events == whole.events


def test_the_envelope_of_two_actuators_has_actuator_2_and_the_dofs_of_every_step(tmp_path):
    """The compare view's body of a maRTHS recording: actuator 2's and the
    DOFs' buckets (their synchronisation errors X - X_target, theta -
    theta_target among them) are those of every recorded step."""
    Run(build_config("marths", sets=["duration=1.5"]), out_dir=tmp_path, run_id="marths").execute()
    path = tmp_path / "marths.mcap"
    rec = load(path)
    assert rec.actuators == 2
    for points in (2, 300, 20000):
        assert_envelope(envelope(path, points), rec, points, TWO_ACTUATORS)
    x_error = rec.signals["X"] - rec.signals["X_target"]
    assert np.abs(x_error).max() > 0          # a lag to show: the check above compares real numbers
