"""Every door the server opens has a limit (issue 15), against a real
`eadc serve`:

* one confinement rule for every file a run reads: a REST run, a campaign
  (checked at the request, and on the workers where the request cannot
  check: a rehearsed campaign), a rehearsal and a replay all refuse a
  canary file outside the data folders with the answer a missing file gets,
  and no byte of it reaches a response or a file (results.parquet included);
* network rigs only to the addresses of --rig-host, only with a token, and
  their failures said as what they are, never with the peer's bytes;
* bounds on replays (at once, slowest, a stop, the whole list) and on
  campaigns (samples, simulated hours), each tested at its edge.
"""
from __future__ import annotations

import contextlib
import json
import socket
import shutil
import subprocess
import sys
import threading

import httpx
import pyarrow.parquet as pq
import pytest

from engine.presets import build_config
from engine.rehearse import rehearse
from engine.signals import SignalFileError

from support.serving import REPO, free_port
from support.emulators import started

pytestmark = pytest.mark.slow   # campaigns: Dask clusters of worker processes

TOKEN = "limits-secret"
SECRET = b"$6$CANARYsalt$Zm9vYmFyQ2FuYXJ5SGFzaA"   # what must never leave the server
SMALL = {"preset": "sim3", "set": {"duration": 0.5, "metrics_start": 0.0}}


def write_canary(path):
    """A file shaped like /etc/shadow: a loader that quotes the start of a bad
    line would quote the hash of line 2."""
    path.write_text(f"root:x:19000:0:99999:7:::\nadmin:{SECRET.decode()}:19000:0:99999:7:::\n")
    return path


def files_hold_secret(*folders) -> list[str]:
    """Every file under ``folders`` that holds any of the canary's secret."""
    out = []
    for folder in folders:
        if folder.exists():
            for p in folder.rglob("*"):
                if p.is_file() and not p.is_symlink() and SECRET in p.read_bytes():
                    out.append(str(p))
    return out


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("limits")
    (root / "data").mkdir()
    write_canary(root / "shadow")                       # outside the data folder
    return root


@pytest.fixture(scope="module")
def server(serve, root):
    """Token, network rigs to 127.0.0.1 only, small campaign bounds: 8 samples, 9 simulated s."""
    s = serve("--campaigns", str(root / "campaigns"), "--data-dir", str(root / "data"), "--campaign-workers", "1",
              "--token", TOKEN, "--rig-host", "127.0.0.1", "--max-campaign-samples", "8",
              "--max-campaign-hours", "0.0025", recordings=root / "recordings")
    s.http.headers["Authorization"] = f"Bearer {TOKEN}"
    s.http.timeout = httpx.Timeout(60.0)    # a shared machine under load: waits, never timed assertions
    s.root = root
    return s


def _stop_campaign(server, cid):
    server.http.post(f"/api/campaigns/{cid}/stop", timeout=httpx.Timeout(60.0))
    assert server.wait_for_campaign(cid, timeout=300.0)["state"] != "running"


def _same_answer(messages: dict[str, str]) -> str:
    """One sentence for every name (each message with its own name taken out)."""
    answers = {m.replace(name, "NAME") for name, m in messages.items()}
    assert len(answers) == 1, answers
    return answers.pop()


# ---- 1. one confinement rule -------------------------------------------------

def test_a_rest_run_refuses_the_canary_as_it_refuses_a_missing_file(server):
    canary, missing = str(server.root / "shadow"), str(server.root / "no-such-file")
    messages = {}
    for name in (canary, missing):
        r = server.http.post("/api/runs", json={"preset": "case1", "overrides": {
            "excitation": {"file": name, "file_dt": 0.01}}})
        assert r.status_code == 422, r.text
        assert SECRET not in r.content and b"root:x" not in r.content
        messages[name] = r.json()["detail"][0]["message"]
    assert "--data-dir" in _same_answer(messages)
    assert files_hold_secret(server.root / "recordings", server.root / "campaigns") == []


def test_a_campaign_naming_the_canary_is_refused_at_the_request(server):
    """The reproduction of issue 15 (excitation.file = a shadow file), and
    the canary hidden among good values of a grid key."""
    canary, missing = str(server.root / "shadow"), str(server.root / "no-such-file")
    (server.root / "data" / "pulse.txt").write_text("0.0\n0.1\n0.0\n" * 50)
    before = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    messages = {}
    for name in (canary, missing):
        for spec in ({"preset": "case1", "set": {"duration": 0.5, "excitation.file": name, "excitation.file_dt": 0.01}},
                     {"preset": "case1", "set": {"duration": 0.5, "excitation.file_dt": 0.01},
                      "grid": {"excitation.file": ["pulse.txt", name]}}):
            r = server.http.post("/api/campaigns", json={"spec": spec, "workers": 1})
            assert r.status_code == 422, r.text
            assert SECRET not in r.content and b"root:x" not in r.content
            (e,) = r.json()["detail"]
            assert e["key"] == "spec.excitation.file" and e["value"] == name
            messages[f"{name}"] = e["message"]
    assert "--data-dir" in _same_answer(messages)
    after = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    assert after == before, "a refused campaign leaves no folder"


def test_an_rls_fir_calibration_is_a_file_of_the_data_folders_as_a_ground_motion_is(server):
    """compensator.calibration names a file the run reads: a REST run and a
    campaign naming the canary are refused as for a missing file, by the
    key; the canary put inside the data folder is refused for what it is
    (not JSON), its text never quoted."""
    canary, missing = str(server.root / "shadow"), str(server.root / "no-such-file")
    rls_fir = {"duration": 0.2, "compensator": {"kind": "rls-fir"}}
    messages = {}
    for name in (canary, missing):
        r = server.http.post("/api/runs", json={"preset": "marths", "overrides": {
            **rls_fir, "compensator": {"kind": "rls-fir", "calibration": name}}})
        assert r.status_code == 422, r.text
        assert SECRET not in r.content and b"root:x" not in r.content
        (e,) = r.json()["detail"]
        assert e["key"] == "compensator.calibration" and e["value"] == name, e
        messages[name] = e["message"]
        r = server.http.post("/api/campaigns", json={"spec": {"preset": "marths", "set": {
            "duration": 0.2, "compensator.kind": "rls-fir", "compensator.calibration": name}}, "workers": 1})
        assert r.status_code == 422, r.text
        (e,) = r.json()["detail"]
        assert e["key"] == "spec.compensator.calibration" and e["value"] == name, e
    assert "--data-dir" in _same_answer(messages)
    shutil.copy(canary, server.root / "data" / "shadow.json")
    r = server.http.post("/api/runs", json={"preset": "marths", "overrides": {
        **rls_fir, "compensator": {"kind": "rls-fir", "calibration": "shadow.json"}}})
    assert r.status_code == 422, r.text
    assert SECRET not in r.content and b"root:x" not in r.content
    assert "is not JSON (line 1, column 1" in r.json()["detail"][0]["message"]
    assert files_hold_secret(server.root / "recordings", server.root / "campaigns") == []


def test_a_rehearsed_campaign_confines_every_worker_and_its_results_hold_no_byte(server):
    """A rehearsed campaign is planned on its workers (the rig is identified
    there first): each worker reads the file under the server's data
    folders, and the row of the canary says what the row of a missing file
    says; results.parquet, downloaded as anyone may, holds none of it."""
    run = server.http.post("/api/runs", json={"preset": "test-c", "overrides": {"duration": 4}})
    assert run.status_code == 201, run.text
    rec = server.wait_for(run.json()["id"], timeout=300)["recording_id"]
    canary, missing = str(server.root / "shadow"), str(server.root / "no-such-file")
    spec = {"preset": "case1", "rehearse": rec, "set": {"duration": 0.5, "excitation.file_dt": 0.01},
            "grid": {"excitation.file": [canary, missing]}}
    r = server.http.post("/api/campaigns", json={"spec": spec, "workers": 1})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    done = server.wait_for_campaign(cid, timeout=300.0)
    assert done["state"] == "completed" and done["summary"]["failed"] == 2, done
    parquet = server.http.get(f"/api/campaigns/{cid}/files/results.parquet")
    assert parquet.status_code == 200
    assert SECRET not in parquet.content and b"root:x" not in parquet.content
    rows = pq.read_table(server.root / "campaigns" / cid / "results.parquet").to_pylist()
    reasons = {row["excitation.file"]: row["reason"] for row in rows}
    assert set(reasons) == {canary, missing} and all(row["state"] == "failed" for row in rows)
    assert "--data-dir" in _same_answer(reasons)
    assert files_hold_secret(server.root / "recordings", server.root / "campaigns") == []


def test_a_rehearsal_under_data_folders_refuses_the_canary_as_a_missing_file(server, tmp_path):
    """``engine.rehearse`` with a server's data folders: the rule of a run."""
    run = server.http.post("/api/runs", json={"preset": "test-c", "overrides": {"duration": 4}})
    assert run.status_code == 201, run.text
    rec = server.root / "recordings" / f"{server.wait_for(run.json()['id'], timeout=300)['recording_id']}.mcap"
    messages = {}
    for name in (str(server.root / "shadow"), str(server.root / "no-such-file")):
        planned = build_config("case1", sets=["duration=0.5", f"excitation.file={name}", "excitation.file_dt=0.01"])
        with pytest.raises(SignalFileError) as err:
            rehearse(rec, planned, out_dir=tmp_path, data_dirs=[server.root / "data"])
        assert SECRET.decode() not in str(err.value) and "root:x" not in str(err.value)
        messages[name] = str(err.value)
    assert "--data-dir" in _same_answer(messages)
    assert list(tmp_path.iterdir()) == []


# ---- 3. campaign bounds ------------------------------------------------------

def test_campaign_samples_are_bounded_at_the_request(server):
    """--max-campaign-samples 8: 8 are accepted, 9 refused with the numbers;
    the count comes before any planning (a bad value in the grid would else
    be the answer), so the issue's 208-byte POST is refused at once."""
    at = {**SMALL, "repeats": 2, "grid": {"compensator.alpha": [10.0, 20.0], "estimator.discretisation":
                                           ["forward", "exact"]}}
    r = server.http.post("/api/campaigns", json={"spec": at, "workers": 1})
    assert r.status_code == 201, r.text
    _stop_campaign(server, r.json()["id"])
    above = {**SMALL, "repeats": 3, "grid": {"compensator.alpha": [10.0, 20.0, 30.0]}}
    r = server.http.post("/api/campaigns", json={"spec": above})
    assert r.status_code == 422, r.text
    message = r.json()["detail"][0]["message"]
    assert "9 samples" in message and "8 this server" in message and "--max-campaign-samples" in message
    huge = {"preset": "sim3", "repeats": 10000, "grid": {"compensator.alpha": [-1.0] * 20}}
    assert len(json.dumps({"spec": huge})) < 300
    r = server.http.post("/api/campaigns", json={"spec": huge})
    assert r.status_code == 422 and "200,000 samples" in r.json()["detail"][0]["message"], r.text


def test_campaign_simulated_time_is_bounded_at_the_request(server):
    """--max-campaign-hours 0.0025 (9 s): 4 samples of 2.25 s accepted, of 2.26 s refused."""
    grid = {"compensator.alpha": [10.0, 20.0, 30.0, 40.0]}
    r = server.http.post("/api/campaigns", json={"spec": {"preset": "sim3", "set": {"duration": 2.25},
                                                          "grid": grid}, "workers": 1})
    assert r.status_code == 201, r.text
    _stop_campaign(server, r.json()["id"])
    for spec in ({"preset": "sim3", "set": {"duration": 2.26}, "grid": grid},
                 {"preset": "sim3", "grid": {**grid, "duration": [0.5, 2.26]}},    # 8 samples, the longest 2.26 s
                 {"preset": "sim3", "grid": grid}):                                # the preset's own 10 s
        r = server.http.post("/api/campaigns", json={"spec": spec})
        assert r.status_code == 422, r.text
        message = r.json()["detail"][0]["message"]
        assert "--max-campaign-hours" in message and "0.0025 h" in message and "samples x" in message, message


# ---- 2. network rigs ---------------------------------------------------------

@contextlib.contextmanager
def listener(host: str, behaviour: str):
    """A TCP server on ``host`` counting its connections: ``silent`` accepts
    and says nothing, ``http`` answers as an HTTP server that refuses the
    request."""
    sock = socket.create_server((host, 0))
    sock.settimeout(0.2)
    accepted, stop, held = [], threading.Event(), []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = sock.accept()
            except (TimeoutError, OSError):
                continue
            accepted.append(1)
            held.append(conn)
            if behaviour == "http":
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 11\r\n\r\nBad Request")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield sock.getsockname()[1], accepted
    finally:
        stop.set()
        thread.join()
        for conn in held:
            conn.close()
        sock.close()


def network_run(server, host: str, port: int, *, headers=None, **rig):
    return server.http.post("/api/runs", headers=headers, json={"preset": "sim3", "overrides": {
        "mode": "realtime", "duration": 0.5, "max_consecutive_overruns": 0, "max_overrun_fraction": 1, "rig": {"kind": "openfresco-tcp", "host": host, "port": port,
                                                       "connect_timeout": 1.0, **rig}}})


def test_a_network_rig_to_an_address_not_allowed_is_refused_before_any_connection(server):
    with listener("127.0.0.2", "silent") as (port, accepted):
        for host in ("127.0.0.2", "localhost"):        # loopback, but not as --rig-host wrote it
            r = network_run(server, host, port)
            assert r.status_code == 403, r.text
            assert "--rig-host" in r.json()["detail"] and "allowed now: 127.0.0.1" in r.json()["detail"]
        assert accepted == [], "the server connected to an address it was not allowed"


def test_a_network_rig_needs_the_token_even_on_loopback(server):
    with listener("127.0.0.1", "silent") as (port, accepted):
        r = network_run(server, "127.0.0.1", port, headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401, r.text
        assert accepted == []


def test_a_network_rig_to_an_allowed_address_runs(server, tmp_path):
    with started({"sim3": ["--preset", "sim3"]}, tmp_path) as emulators:
        r = network_run(server, "127.0.0.1", emulators["sim3"].port)
        assert r.status_code == 201, r.text
        done = server.wait_for(r.json()["id"], timeout=300)
    assert done["state"] == "completed" and done["rig"] == "openfresco-tcp", done


@pytest.mark.parametrize("behaviour,says", [
    ("refused", "connection refused"),
    ("silent", "timed out"),
    ("http", "bad handshake"),
])
def test_network_rig_failures_say_what_they_are_and_never_what_the_peer_sent(server, behaviour, says):
    before = {x["id"] for x in server.http.get("/api/recordings").json()}
    if behaviour == "refused":
        port, accepted = free_port(), []
        r = network_run(server, "127.0.0.1", port)
    else:
        with listener("127.0.0.1", behaviour) as (port, accepted):
            r = network_run(server, "127.0.0.1", port)
    assert r.status_code == 502, r.text
    detail = r.json()["detail"]
    assert says in detail and f"127.0.0.1:{port}" in detail, detail
    assert "recording" not in detail and "free space" not in detail, "a network fault read as a disk error"
    assert b"HTTP/1.1" not in r.content and b"Bad Request" not in r.content
    assert {x["id"] for x in server.http.get("/api/recordings").json()} == before
    assert server.http.get("/api/health").json()["active_run"] is None


# ---- replays: confinement and bounds, on a server with the viewer ------------

@pytest.fixture(scope="module")
def viewer_server(serve, root):
    """The viewer on; network rigs allowed to 127.0.0.1 but no token; the
    default replay bounds (2 at once, 0.1 x real time at the slowest)."""
    s = serve("--rig-host", "127.0.0.1", viewer=True, recordings=root / "viewer-recordings")
    s.http.timeout = httpx.Timeout(60.0)
    run = s.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 10}})
    assert run.status_code == 201, run.text
    s.rec = s.wait_for(run.json()["id"], timeout=300)["recording_id"]
    return s


def test_a_network_rig_on_a_server_without_a_token_is_refused(viewer_server):
    with listener("127.0.0.1", "silent") as (port, accepted):
        r = network_run(viewer_server, "127.0.0.1", port)
        assert r.status_code == 403, r.text
        assert "--token" in r.json()["detail"] and accepted == []


def test_a_replay_reads_only_recordings_of_the_folder(viewer_server, root):
    """A name that leads out of the recordings folder to the canary gets the
    answer the same name leading to nothing gets, and no byte of the file."""
    folder = root / "viewer-recordings"
    (folder / "escape.mcap").symlink_to(root / "shadow")
    (folder / "dangling.mcap").symlink_to(root / "no-such-file")
    for canary, missing in (("..%2Fshadow", "..%2Fno-such-file"), ("..%2F..%2F" + root.name + "%2Fshadow",
                            "..%2F..%2F" + root.name + "%2Fno-such-file"), ("escape", "dangling")):
        answers = set()
        for rec_id in (canary, missing):
            r = viewer_server.http.post(f"/api/recordings/{rec_id}/replay", json={"speed": 1})
            assert r.status_code in (403, 404, 405), r.text     # 405: the decoded '/' leads to another route
            assert SECRET not in r.content and b"root:x" not in r.content
            answers.add((r.status_code, r.json()["detail"].replace(rec_id, "ID")))
        assert len(answers) == 1, answers
    assert _replays(viewer_server) == {}


def _replays(server):
    return {x["replay_id"]: x for x in server.http.get("/api/replays").json()}


def test_replays_are_bounded_listed_and_stopped(viewer_server):
    """Two at once (the default) are accepted, a third gets 429 naming the
    flag; GET /api/replays shows them all; a stop ends one at once, and its
    seat is free again."""
    s, rec = viewer_server, viewer_server.rec
    ids = []
    try:
        for _ in range(2):
            r = s.http.post(f"/api/recordings/{rec}/replay", json={"speed": 1})
            assert r.status_code == 202, r.text
            ids.append(r.json()["replay_id"])
        r = s.http.post(f"/api/recordings/{rec}/replay", json={"speed": 1})
        assert r.status_code == 429, r.text
        assert "--max-replays 2" in r.json()["detail"] and "/api/replays/" in r.json()["detail"]
        listed = _replays(s)
        assert {listed[i]["state"] for i in ids} == {"replaying"}
        stopped = s.http.post(f"/api/replays/{ids[0]}/stop", timeout=httpx.Timeout(30.0))
        assert stopped.status_code == 200 and stopped.json()["state"] == "stopped", stopped.text
        r = s.http.post(f"/api/recordings/{rec}/replay", json={"speed": 1})
        assert r.status_code == 202, r.text
        ids.append(r.json()["replay_id"])
        assert set(ids) <= set(_replays(s))
        assert s.http.post("/api/replays/no-such-replay/stop").status_code == 404
    finally:
        for i in ids:
            s.http.post(f"/api/replays/{i}/stop", timeout=httpx.Timeout(30.0))
    assert all(x["state"] != "replaying" for x in _replays(s).values())
    # more than the 10 a recording used to list: every replay is in the list
    for _ in range(11):
        r = s.http.post(f"/api/recordings/{rec}/replay", json={"fastest": True})
        assert r.status_code in (202, 429), r.text
        if r.status_code == 202:
            ids.append(r.json()["replay_id"])
            s.http.post(f"/api/replays/{ids[-1]}/stop", timeout=httpx.Timeout(30.0))
    assert set(ids) <= set(_replays(s)) and len(ids) > 10
    assert set(ids) <= {x["replay_id"] for x in s.http.get(f"/api/recordings/{rec}").json()["replays"]}


def test_the_slowest_replay_is_the_minimum_speed(viewer_server):
    s, rec = viewer_server, viewer_server.rec
    r = s.http.post(f"/api/recordings/{rec}/replay", json={"speed": 0.1})
    assert r.status_code == 202, r.text
    s.http.post(f"/api/replays/{r.json()['replay_id']}/stop", timeout=httpx.Timeout(30.0))
    r = s.http.post(f"/api/recordings/{rec}/replay", json={"speed": 0.0999})
    assert r.status_code == 422, r.text
    (e,) = r.json()["detail"]
    assert e["key"] == "speed" and "--min-replay-speed" in e["message"] and "0.1" in e["message"]


def test_every_bound_is_in_the_openapi_and_the_help(viewer_server):
    schema = viewer_server.http.get("/openapi.json").json()
    text = json.dumps(schema)
    for flag in ("--max-replays", "--min-replay-speed", "--max-campaign-samples", "--max-campaign-hours",
                 "--rig-host"):
        assert flag in text, flag
    assert schema["components"]["schemas"]["ReplayRequest"]["properties"]["speed"]["minimum"] == 0.1
    assert {"/api/replays", "/api/replays/{replay_id}/stop"} <= set(schema["paths"])
    help_text = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--help"], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout
    for flag in ("--max-replays", "--min-replay-speed", "--max-campaign-samples", "--max-campaign-hours",
                 "--rig-host"):
        assert flag in help_text, flag
