"""The live stream of a run with two actuators (issue 21, item 4): actuator
2's signals and the DOFs, asked and imposed, their window min and max, and
actuator 2's interlock quantities, each the run's own MCAP file at those
steps; a one-actuator run's messages keep exactly the keys they had.
Against a real ``eadc serve``; the file read with engine.recording.load."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect as ws_connect

from engine.recording import load

# a one-actuator run's messages as the stream sent them before two actuators
# were streamed (written out from that code's messages, not from server.tap)
ONE_ACTUATOR_SAMPLES = ["type", "t", "d", "r", "y", "F", "xg_dd", "tau_hat", "k_hat", "tau_true", "k_true",
                        "lateness", "rtt", "stability_margin", "target", "min", "max", "peak", "every", "dt",
                        "last_step", "last_t", "step_wall", "lost", "wall"]
ONE_ACTUATOR_SIGNALS = ["t", "d", "r", "y", "F", "xg_dd", "tau_hat", "k_hat", "tau_true", "k_true", "lateness",
                        "rtt", "stability_margin", "target"]
ONE_ACTUATOR_PEAKS = ["abs_r", "abs_y", "abs_F", "abs_error", "rate"]
ONE_ACTUATOR_STATUS = ["type", "id", "preset", "state", "reason", "verdict", "cause", "progress", "steps", "n_steps",
                       "simulated_s", "elapsed_s", "started_at", "latest", "timing", "stability", "metrics",
                       "recording", "waiting", "opensees", "recording_id", "mode", "rig", "compensator", "safety",
                       "stop_plan", "has_force", "n_events", "new_events"]
# what a run with two actuators adds
ACTUATOR_2 = ["d_2", "r_2", "y_2", "F_2", "tau_hat_2", "k_hat_2"]
DOFS = ["X_target", "theta_target", "X", "theta", "X_error", "theta_error"]
PEAKS_2 = ["abs_r_2", "abs_y_2", "abs_F_2", "abs_error_2", "rate_2"]
INTERLOCKS = ("max_r", "max_y", "max_F", "max_error", "max_rate")     # each actuator's, in actuator_safety


def whole_stream(server, run_id: str, peaks: bool = True) -> tuple[list[dict], list[dict]]:
    """Every samples and status message of a run's stream, until it closes
    (the run has ended: its tap holds the whole run)."""
    samples, statuses = [], []
    url = f"ws://127.0.0.1:{server.port}/api/runs/{run_id}/stream?rate=50&peaks={str(peaks).lower()}"
    with ws_connect(url) as ws:
        try:
            while True:
                msg = json.loads(ws.recv(timeout=60))
                (samples if msg["type"] == "samples" else statuses).append(msg)
        except ConnectionClosed as exc:
            closed = exc      # who closed, and why (the server's 1000 once the run has ended)
    assert statuses and statuses[-1]["state"] == "completed", (closed, statuses[-1:])
    return samples, statuses


def start(server, preset: str, **overrides) -> dict:
    server.wait_until_idle(60)     # a cold numba cache: the run before may still be compiling
    r = server.http.post("/api/runs", json={"preset": preset, "overrides": overrides})
    assert r.status_code == 201, r.text
    return r.json()


def steps_of(msg: dict) -> np.ndarray:
    """The step of each sample: the first of its window, the last being ``last_step``."""
    n = len(msg["t"])
    return msg["last_step"] - msg["every"] * np.arange(n - 1, -1, -1)


def values(x) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in x], dtype=float)


@pytest.fixture(scope="module")
def marths(server):
    """A 3 s maRTHS run (3,072 steps at dt = 1/1024 s), its whole stream and its file."""
    run = start(server, "marths", duration=3)
    samples, statuses = whole_stream(server, run["id"])
    status = server.wait_for(run["id"])
    rec = load(Path(status["recording"]))
    assert rec.actuators == 2 and rec.n_steps == 3072
    return run, samples, statuses, rec


def test_two_actuators_stream_actuator_2_and_the_dofs_as_recorded(marths):
    """Each sample of r_2, y_2, X, theta (and the rest of actuator 2's and
    the DOFs' columns) is the file's row at its step; each window's min and
    max are the file's over the window's steps; X_error, theta_error are
    imposed minus asked."""
    _, samples, _, rec = marths
    s = rec.signals
    file_rows = {name: s[name] for name in ACTUATOR_2 + DOFS[:4]}
    file_rows["X_error"] = s["X"] - s["X_target"]
    file_rows["theta_error"] = s["theta"] - s["theta_target"]
    seen = 0
    for msg in samples:
        after = ONE_ACTUATOR_SAMPLES.index("target") + 1          # actuator 1's signals, then these
        assert list(msg) == ONE_ACTUATOR_SAMPLES[:after] + ACTUATOR_2 + DOFS + ONE_ACTUATOR_SAMPLES[after:]
        assert list(msg["min"]) == list(msg["max"]) == ONE_ACTUATOR_SIGNALS + ACTUATOR_2 + DOFS
        k, e = steps_of(msg), msg["every"]
        np.testing.assert_array_equal(values(msg["t"]), s["t"][k])
        for name, x in file_rows.items():
            np.testing.assert_array_equal(values(msg[name]), x[k], err_msg=name)
            lo = [x[a:a + e].min() for a in k]
            hi = [x[a:a + e].max() for a in k]
            np.testing.assert_array_equal(values(msg["min"][name]), lo, err_msg=name)
            np.testing.assert_array_equal(values(msg["max"][name]), hi, err_msg=name)
        seen += len(k)
    assert seen == -(-rec.n_steps // samples[0]["every"])          # every window of the run, once
    assert np.abs(file_rows["X_error"]).max() > 0 and np.ptp(s["r_2"]) > 0   # numbers that move


def test_two_actuators_stream_actuator_2s_interlock_peaks_over_each_window(marths):
    """peak.abs_r_2 ... rate_2 of a window are the maxima over the file's
    rows of that window of |r_2|, |y_2|, |F_2|, |r_2[k-1] - y_2[k]| and
    |r_2[k] - r_2[k-1]| / dt, with r_2[-1] = 0: from actuator 2's columns,
    not actuator 1's."""
    _, samples, _, rec = marths
    s, dt = rec.signals, rec.config["dt"]
    r, y, F = s["r_2"], s["y_2"], s["F_2"]
    r_prev = np.r_[0.0, r[:-1]]
    derived = {"abs_r_2": np.abs(r), "abs_y_2": np.abs(y), "abs_F_2": np.abs(F),
               "abs_error_2": np.abs(r_prev - y), "rate_2": np.abs(r - r_prev) / dt}
    for msg in samples:
        assert list(msg["peak"]) == ONE_ACTUATOR_PEAKS + PEAKS_2
        k, e = steps_of(msg), msg["every"]
        for name, x in derived.items():
            np.testing.assert_array_equal(values(msg["peak"][name]), [x[a:a + e].max() for a in k], err_msg=name)
    # and the first window's rate starts from rest, as the interlock's does
    assert samples[0]["peak"]["rate_2"][0] == max(derived["rate_2"][:samples[0]["every"]])
    # numbers that tell the actuators apart: actuator 1's rate is another
    assert derived["rate_2"].max() > 0 and not np.array_equal(derived["rate_2"], np.abs(np.diff(s["r"], prepend=0)) / dt)


def test_two_actuators_say_so_in_their_status(marths):
    run, _, statuses, _ = marths
    assert run["actuators"] == 2
    assert all(st["actuators"] == 2 for st in statuses)
    assert list(statuses[-1]) == ONE_ACTUATOR_STATUS[:-2] + ["actuators", "actuator_safety"] + ONE_ACTUATOR_STATUS[-2:]
    shared = {k: statuses[-1]["safety"][k] for k in INTERLOCKS}
    for limits in statuses[-1]["actuator_safety"]:        # neither has limits of its own: rig.safety's
        assert {k: limits[k] for k in INTERLOCKS} == shared


def test_each_actuators_own_limits_are_in_the_status_and_trip_that_actuator(server):
    """rig.actuators[1].safety.max_r below actuator 2's peak: the status
    gives actuator 2 that limit and actuator 1 rig.safety's, and the run
    trips on actuator 2 at it: the limits the dashboard's bars are read
    against are those the interlocks hold to."""
    free = start(server, "marths", duration=2)
    samples, _ = whole_stream(server, free["id"])
    own = 0.9 * max(max(v for v in msg["peak"]["abs_r_2"] if v is not None) for msg in samples)
    run = start(server, "marths", duration=2, rig={"actuators": [{}, {"safety": {"max_r": own}}]})
    status = server.wait_for(run["id"])
    shared = status["safety"]
    assert status["actuator_safety"][0]["max_r"] == shared["max_r"] == 0.25
    assert status["actuator_safety"][1]["max_r"] == own
    assert {k: status["actuator_safety"][1][k] for k in INTERLOCKS if k != "max_r"} \
        == {k: shared[k] for k in INTERLOCKS if k != "max_r"}
    assert status["state"] == "aborted" and "rig.actuators[1].safety.max_r" in status["reason"], status["reason"]


@pytest.mark.parametrize("peaks", [True, False])
def test_a_one_actuator_runs_stream_keeps_its_keys(server, peaks):
    run = start(server, "sim3", duration=1, mode="fast")
    samples, statuses = whole_stream(server, run["id"], peaks)
    assert samples and "actuators" not in run
    for msg in samples:
        assert list(msg) == [k for k in ONE_ACTUATOR_SAMPLES if peaks or k not in ("min", "max", "peak")]
        if peaks:
            assert list(msg["min"]) == list(msg["max"]) == ONE_ACTUATOR_SIGNALS
            assert list(msg["peak"]) == ONE_ACTUATOR_PEAKS
    for st in statuses:
        assert list(st) == ONE_ACTUATOR_STATUS
