"""The station's truth over the API (issue 17), against a real
``python -m server.cli serve``: one verdict per run in the engine's status,
the stream and the recording (completed, completed-not-realtime, stopped,
emergency-stopped, aborted with its cause, safe-state while the hold and
ramp run), the latch a trip sets until POST /api/alarms/ack, recorded with
wall-clock time and client address in the live run's events and in
alarms.jsonl, which a restart reads back; and the plan of a run (limits,
stop plan) before it starts."""
from __future__ import annotations

import json
import os
import signal
import time
import warnings

import httpx
import pytest

from engine.recording import load
from support.app import InProcess
from support.serving import Api, Server

pytestmark = pytest.mark.alone   # a trip to the bar within 200 ms, realtime runs stretched on purpose

NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}
TOKEN = "station-token"


def start(server: Api, preset: str = "sim3", **overrides) -> dict:
    r = server.http.post("/api/runs", json={"preset": preset, "overrides": overrides},
                         headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 201, r.text
    return r.json()


def recording(server: Api, rec_id: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load(server.recordings / f"{rec_id}.mcap")


def ack(server: Api, token: str | None = TOKEN) -> httpx.Response:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return server.http.post("/api/alarms/ack", headers=headers)


@pytest.mark.slow
def test_verdicts_latch_ack_and_the_log_survives_a_restart(tmp_path):
    folder = tmp_path / "recordings"
    server = Server(folder, "--token", TOKEN)
    try:
        ok = server.wait_for(start(server, duration=0.5)["id"])
        assert (ok["state"], ok["verdict"], ok["cause"]) == ("completed", "completed", None)
        assert server.http.get("/api/health").json()["alarms_latched"] is False

        tripped = server.wait_for(start(server, duration=1, rig={"safety": {"max_error": 1e-4}})["id"])
        assert (tripped["state"], tripped["verdict"], tripped["cause"]) == ("aborted", "aborted",
                                                                           "interlock:max_error")
        assert all("wall" in e for e in tripped["events"])           # wall-clock time on every event
        rec = [r for r in server.http.get("/api/recordings").json() if r["id"] == tripped["recording_id"]][0]
        assert (rec["verdict"], rec["cause"]) == ("aborted", "interlock:max_error")
        assert "verdict" not in rec["metrics"]
        health = server.http.get("/api/health").json()
        assert health["alarms_latched"] is True and health["alarms_unacknowledged"] == 1
        pending = server.http.get("/api/alarms").json()["pending"]
        assert [(p["run_id"], p["cause"]) for p in pending] == [(tripped["id"], "interlock:max_error")]

        assert ack(server, token=None).status_code == 401                  # the token where one is set
        assert server.http.get("/api/alarms").json()["latched"] is True
    finally:
        server.close()

    # a restart keeps the latch: it is read back from alarms.jsonl
    server = Server(folder, "--token", TOKEN)
    try:
        assert server.http.get("/api/alarms").json()["latched"] is True
        r = ack(server)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["latched"] is False and body["client"] == "127.0.0.1" and body["acknowledged"] == [tripped["id"]]
        lines = [json.loads(line) for line in (folder / "alarms.jsonl").read_text().splitlines()]
        assert [x["kind"] for x in lines] == ["trip", "ack"] and lines[1]["wall"] == body["wall"]
    finally:
        server.close()
    server = Server(folder, "--token", TOKEN)
    try:
        assert server.http.get("/api/alarms").json()["latched"] is False
    finally:
        server.close()


@pytest.mark.slow
def test_safe_state_emergency_and_an_ack_in_the_live_run(tmp_path):
    server = Server(tmp_path / "recordings", "--token", TOKEN)
    try:
        # a trip at about 0.4 s of a realtime run, then 1 s of hold and 1 s of ramp on the wall clock
        run = start(server, mode="realtime", duration=3, **NO_WATCHDOG,
                    rig={"safety": {"max_r": 0.002, "hold_time": 1.0, "ramp_time": 1.0}})
        s = server.wait_for(run["id"], states=("safe-state",), key="verdict", timeout=60)
        assert s["verdict"] == "safe-state" and s["state"] == "running", s
        assert s["cause"] == "interlock:max_r" and "rig.safety.max_r" in s["reason"]
        assert ack(server).status_code == 200                          # acknowledged while the rig ramps
        done = server.wait_for(run["id"], timeout=60)
        assert done["verdict"] == "aborted"
        acks = [e for e in done["events"] if e["kind"] == "acknowledge"]
        assert len(acks) == 1 and acks[0]["values"]["client"] == "127.0.0.1", done["events"]
        rec = recording(server, done["recording_id"])
        assert any(e["kind"] == "acknowledge" for e in rec.events)    # in the recording too
        assert rec.metrics["verdict"] == "aborted"

        ack(server)
        run = start(server, mode="realtime", duration=5, **NO_WATCHDOG)
        server.wait_for(run["id"], states=("running",), timeout=30)
        r = server.http.post(f"/api/runs/{run['id']}/emergency-stop", headers={"Authorization": f"Bearer {TOKEN}"})
        assert (r.json()["state"], r.json()["verdict"], r.json()["cause"]) == ("stopped", "emergency-stopped",
                                                                               "emergency-stop")
        assert server.http.get("/api/alarms").json()["latched"] is True   # an emergency stop latches too
        ack(server)
        run = start(server, mode="realtime", duration=5, **NO_WATCHDOG)
        server.wait_for(run["id"], states=("running",), timeout=30)
        r = server.http.post(f"/api/runs/{run['id']}/stop", headers={"Authorization": f"Bearer {TOKEN}"})
        assert (r.json()["state"], r.json()["verdict"]) == ("stopped", "stopped")
        assert server.http.get("/api/alarms").json()["latched"] is False   # a plain stop does not
    finally:
        server.close()


@pytest.mark.slow
def test_a_stretched_realtime_run_is_completed_not_realtime(tmp_path):
    """The whole server stopped (SIGSTOP) for 0.3 s of a 2 s realtime run:
    the test stretched by more than 1 %; state completed, verdict not."""
    server = Server(tmp_path / "recordings", "--token", TOKEN)
    try:
        run = start(server, mode="realtime", duration=2, **NO_WATCHDOG)
        # "running" comes before the kernels are loaded and the clock starts:
        # a stall then would stretch nothing, so wait for steps being taken
        deadline = time.monotonic() + 30
        while server.http.get(f"/api/runs/{run['id']}").json()["steps"] < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(server.proc.pid, signal.SIGSTOP)
        time.sleep(0.3)   # the stall itself, not a wait for a condition
        os.kill(server.proc.pid, signal.SIGCONT)
        done = server.wait_for(run["id"], timeout=60)
        assert done["state"] == "completed" and done["verdict"] == "completed-not-realtime", done
        assert "stretched" in done["cause"] and "not real time" in done["reason"] and "limit 1 %" in done["reason"]
        rec = [r for r in server.http.get("/api/recordings").json() if r["id"] == done["recording_id"]][0]
        assert rec["verdict"] == "completed-not-realtime" and rec["state"] == "completed"
    finally:
        server.close()


def test_plan_before_a_run_comes_from_the_engine(tmp_path):
    server = InProcess(tmp_path / "recordings")
    try:
        r = server.http.post("/api/config/plan", json={"preset": "sim3", "overrides": {"mode": "realtime"}})
        assert r.status_code == 200, r.text
        plan = r.json()
        cfg = server.http.get("/api/presets").json()
        sim3 = [p for p in cfg if p["name"] == "sim3"][0]["config"]
        assert plan["safety"]["max_F"] == sim3["rig"]["safety"]["max_F"]
        assert plan["stop_plan"]["paced"] is True and plan["stop_plan"]["hold_s"] > 0
        # the preset leaves it unset; the engine's derived default is what the run holds to
        assert sim3["max_consecutive_overruns"] is None and plan["watchdog"]["max_consecutive_overruns"] >= 1
        bad = server.http.post("/api/config/plan", json={"preset": "sim3", "overrides": {"dt": -1}})
        assert bad.status_code == 422
        assert "actuators" not in plan and "actuator_safety" not in plan   # one actuator: the keys it had
        # two actuators: each one's limits, the run's own (status.actuator_safety) before it starts
        own = {"duration": 0.2, "rig": {"actuators": [{}, {"safety": {"max_r": 0.2, "max_y": 0.21}}]}}
        two = server.http.post("/api/config/plan", json={"preset": "marths", "overrides": own}).json()
        assert two["actuators"] == 2
        assert [(a["max_r"], a["max_y"]) for a in two["actuator_safety"]] == [(0.25, two["safety"]["max_y"]),
                                                                              (0.2, 0.21)]
        run = server.http.post("/api/runs", json={"preset": "marths", "overrides": own})
        assert run.status_code == 201, run.text
        assert server.wait_for(run.json()["id"])["actuator_safety"] == two["actuator_safety"]
    finally:
        server.close()
