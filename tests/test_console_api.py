"""What the operator console asks of the API, against a real
``python -m server.cli serve``: a recording decimated to a bounded number of
points with its peaks, operator notes beside the recording, the emergency
stop and what Stop will do, the run's interlock limits, and an OpenAPI
schema a client generator takes whole."""
from __future__ import annotations

import hashlib
import json
import time
import warnings

import numpy as np
import pytest

from engine.recording import load
from support.serving import Server
from support.envelope import assert_envelope

# realtime runs here are about stopping, not the watchdog: a busy machine must not end them
NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}


def finished(server: Server, preset: str, **overrides) -> dict:
    r = server.http.post("/api/runs", json={"preset": preset, "overrides": overrides})
    assert r.status_code == 201, r.text
    done = server.wait_for(r.json()["id"])
    assert done["state"] == "completed", done["reason"]
    return done


def moving(server: Server, preset: str = "sim3", **overrides) -> dict:
    """A realtime run, once it has moved a little."""
    body = {"preset": preset, "overrides": {"mode": "realtime", "duration": 60, **NO_WATCHDOG, **overrides}}
    r = server.http.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    run = r.json()
    deadline = time.monotonic() + 60
    while server.http.get(f"/api/runs/{run['id']}").json()["simulated_s"] < 0.3:
        assert time.monotonic() < deadline, "the realtime run does not move"
        time.sleep(0.02)
    return run


@pytest.mark.parametrize("points", [2, 101, 1000, 20000])
def test_signals_are_bounded_and_keep_every_peak(server, points):
    """sim3, 2000 steps: never more than ``points`` values per signal, each
    bucket's min and max those of the file's own steps (read with the
    engine's reader), y - d among them, the true values of the simulated
    plant, no F for a plant without a specimen."""
    done = finished(server, "sim3", duration=2)
    rec_id = done["recording_id"]
    r = server.http.get(f"/api/recordings/{rec_id}/signals", params={"points": points})
    assert r.status_code == 200, r.text
    body = r.json()
    rec = load(server.recordings / f"{rec_id}.mcap")
    assert rec.n_steps == 2000
    assert_envelope(body, rec, points, {"tau_hat", "k_hat", "tau_true", "k_true", "d", "r", "y", "error"})
    assert body["metrics"]["nrms_pct"] == done["metrics"]["nrms_pct"]


def test_signals_of_a_rig_with_force_and_of_bad_requests(server):
    done = finished(server, "test-a", duration=0.5)
    body = server.http.get(f"/api/recordings/{done['recording_id']}/signals", params={"points": 50}).json()
    assert "F" in body["signals"] and max(body["signals"]["F"]["max"]) > 1e3      # N: the isolator's force
    for points in (0, 1, 20001, "many"):
        r = server.http.get(f"/api/recordings/{done['recording_id']}/signals", params={"points": points})
        assert r.status_code == 422 and r.json()["detail"][0]["key"] == "query.points", points
    assert server.http.get("/api/recordings/nope/signals").status_code == 404


def test_a_recording_being_written_is_not_plotted_until_its_run_ends(server):
    run = moving(server)
    try:
        r = server.http.get(f"/api/recordings/{run['recording_id']}/signals")
        assert r.status_code == 409 and "being written" in r.json()["detail"]
        assert server.http.get("/api/recordings").json()[0]["state"] == "running"
    finally:
        server.http.post(f"/api/runs/{run['id']}/stop")
    assert server.http.get(f"/api/recordings/{run['recording_id']}/signals").status_code == 200


def sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_notes_live_beside_the_recording_which_is_never_rewritten_and_go_with_it(server):
    done = finished(server, "sim3", duration=0.5)
    rec_id = done["recording_id"]
    mcap = server.recordings / f"{rec_id}.mcap"
    sidecar = server.recordings / f"{rec_id}.notes.json"
    before = sha(mcap)
    assert server.http.get(f"/api/recordings/{rec_id}/notes").json() == {"text": "", "updated_at": None}

    r = server.http.post(f"/api/recordings/{rec_id}/notes", json={"text": "actuator 2 re-shimmed; α = 10 ✓"})
    assert r.status_code == 200, r.text
    assert json.loads(sidecar.read_text(encoding="utf-8"))["text"] == "actuator 2 re-shimmed; α = 10 ✓"
    assert r.json()["updated_at"]
    row = next(x for x in server.http.get("/api/recordings").json() if x["id"] == rec_id)
    assert row["notes"] == "actuator 2 re-shimmed; α = 10 ✓"
    assert row["mode"] == "fast" and row["compensator"] == "eadc" and row["rig"] == "first-order"
    server.http.post(f"/api/recordings/{rec_id}/notes", json={"text": "second thoughts"})
    assert server.http.get(f"/api/recordings/{rec_id}/notes").json()["text"] == "second thoughts"
    assert sha(mcap) == before, "the notes rewrote the recording"
    assert [p.name for p in server.recordings.iterdir() if p.name.startswith(".eadc-notes")] == []

    r = server.http.post(f"/api/recordings/{rec_id}/notes", json={"text": "x" * 4001})
    assert r.status_code == 422 and r.json()["detail"][0]["key"] == "text"
    assert server.http.get(f"/api/recordings/{rec_id}/notes").json()["text"] == "second thoughts"

    sidecar.write_text("{not json")           # edited by hand, badly: said so, nothing else breaks
    r = server.http.get(f"/api/recordings/{rec_id}/notes")
    assert r.status_code == 409 and f"{rec_id}.notes.json" in r.json()["detail"] and "fix it" in r.json()["detail"]
    assert next(x for x in server.http.get("/api/recordings").json() if x["id"] == rec_id)["notes"] is None

    assert server.http.delete(f"/api/recordings/{rec_id}").status_code == 204
    assert not mcap.exists() and not sidecar.exists()
    assert server.http.post(f"/api/recordings/{rec_id}/notes", json={"text": "late"}).status_code == 404
    assert not sidecar.exists()


def steps_of_safe_state(server: Server, rec_id: str) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load(server.recordings / f"{rec_id}.mcap").metrics["safe_state_steps"]


@pytest.mark.slow
def test_stop_and_emergency_stop_take_what_the_stop_plan_says(server):
    """max_rate none: Stop holds 0.5 s and ramps 2 s (2500 steps at 1 ms),
    the emergency stop holds one step and ramps over emergency_ramp_time
    (0.5 s), as the run's stop_plan says before either is pressed; both
    end 'stopped', the emergency one with an alarm event of its own."""
    overrides = {"rig": {"safety": {"max_rate": None}}}
    run = moving(server, **overrides)
    status = server.http.get(f"/api/runs/{run['id']}").json()
    plan = status["stop_plan"]
    assert plan["paced"] and not plan["rate_limited"]
    assert (plan["hold_s"], plan["ramp_s"]) == pytest.approx((0.5, 2.0))
    assert (plan["emergency_hold_s"], plan["emergency_ramp_s"]) == pytest.approx((0.001, 0.5))
    assert status["safety"]["max_rate"] is None and status["safety"]["max_error"] == pytest.approx(0.0625)
    assert status["safety"]["min_stability_margin"] is None            # the slot, until the engine has one
    assert status["config"]["rig"]["safety"]["max_rate"] is None and status["compensator"] == "eadc"
    assert status["timing"]["max_consecutive_overruns"] == 0 and "overrun_pct" in status["timing"]
    t0 = time.monotonic()
    stopped = server.http.post(f"/api/runs/{run['id']}/stop", timeout=30).json()
    normal_s = time.monotonic() - t0
    assert stopped["state"] == "stopped"
    assert steps_of_safe_state(server, stopped["recording_id"]) == 500 + 2000

    run = moving(server, **overrides)
    t0 = time.monotonic()
    r = server.http.post(f"/api/runs/{run['id']}/emergency-stop", timeout=30)
    emergency_s = time.monotonic() - t0
    assert r.status_code == 200, r.text
    done = r.json()
    assert done["state"] == "stopped" and done["reason"] == "emergency stop by the operator"
    assert steps_of_safe_state(server, done["recording_id"]) == 1 + 500
    alarm = [e for e in done["events"] if e["kind"] == "emergency-stop"]
    assert len(alarm) == 1 and alarm[0]["severity"] == "alarm"
    assert emergency_s < normal_s - 1.0, (emergency_s, normal_s)
    # an ended run: unchanged, as Stop
    again = server.http.post(f"/api/runs/{run['id']}/emergency-stop").json()
    assert again["state"] == "stopped" and again["reason"] == done["reason"]
    assert server.http.post("/api/runs/nope/emergency-stop").status_code == 404


def test_the_emergency_ramp_runs_at_max_rate(server):
    """max_rate 0.05 m/s (a 2 mm sine at 2 Hz moves at 25 mm/s at most):
    after one step of hold the ramp from the last command r_hold takes
    |r_hold| / (max_rate dt) steps, never a jump."""
    run = moving(server, rig={"safety": {"max_rate": 0.05}}, excitation={"amplitude": 0.002})
    done = server.http.post(f"/api/runs/{run['id']}/emergency-stop", timeout=30).json()
    assert done["reason"] == "emergency stop by the operator", done["reason"]
    rec = load(server.recordings / f"{done['recording_id']}.mcap")
    n_test = rec.metrics["test_steps"]
    r = rec.signals["r"]
    ramp = r[n_test:]
    assert np.max(np.abs(np.diff(r[n_test - 1:]))) <= 0.05 * 1e-3 + 1e-12       # at most max_rate * dt a step
    assert ramp[-1] == 0.0
    expected = 1 + int(np.ceil(abs(r[n_test - 1]) / (0.05 * 1e-3) - 1e-9))
    assert len(ramp) == expected


def test_every_operation_has_a_short_id_and_every_field_one_json_type(server):
    spec = server.http.get("/openapi.json").json()
    ids = [op["operationId"] for ops in spec["paths"].values() for op in ops.values()]
    assert len(ids) == len(set(ids))
    assert {"start_run", "get_run", "stop_run", "emergency_stop_run", "replay_recording", "download_recording",
            "get_recording_signals", "save_recording_notes"} <= set(ids)
    for op_id in ids:
        assert "_api_" not in op_id and len(op_id) <= 30, op_id

    def walk(node, where):
        if isinstance(node, dict):
            if "enum" in node:
                assert len({type(v) for v in node["enum"]}) == 1, (where, node["enum"])
            for key in ("anyOf", "oneOf"):
                if key in node:
                    # the alternatives that are types; a bare constraint (the
                    # "required" sets of RunRequest's not: preset or config) is none
                    types = [s.get("type", s.get("$ref")) for s in node[key]
                             if s.get("type") != "null" and ("type" in s or "$ref" in s)]
                    assert len(types) <= 1, (where, node[key])
            for k, v in node.items():
                walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{where}[{i}]")
    walk(spec["components"]["schemas"], "schemas")
