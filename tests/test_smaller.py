"""The smaller doors of issue 15 (item 7): strict booleans, preset and config
exclusive in the schema, a stream's bad rate told apart from a cross-site
refusal, the scheme in the same-origin check, symbolic links among the
campaigns, and the Rerun web viewer's port.  The application in process
where no socket is needed; a real server for the WebSocket and the guard."""
from __future__ import annotations

import json
import socket

import httpx
import jsonschema_rs
import pyarrow as pa
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from engine.campaign.store import ResultsStore
from server.viewer import Viewer
from support.app import app_client


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    folder = tmp_path_factory.mktemp("app")
    with app_client(folder) as c:
        (folder / "recordings" / "r1.mcap").write_bytes(b"")
        c.folder = folder
        yield c


@pytest.mark.parametrize("url, body, key", [
    ("/api/recordings/r1/replay", {"fastest": 0}, "fastest"),
    ("/api/recordings/r1/replay", {"fastest": "yes"}, "fastest"),
    ("/api/recordings/r1/replay", {"fastest": 1.0}, "fastest"),
    ("/api/runs", {"preset": "sim3", "overrides": {"rig": {"quantise": 0}}}, "rig.quantise"),
    ("/api/runs", {"preset": "sim3", "overrides": {"estimator": {"hold_on_saturation": "false"}}},
     "estimator.hold_on_saturation"),
    ("/api/runs", {"config": {"rig": {"kind": "openfresco-tcp", "poll": 1}}}, "rig.poll"),
])
def test_a_boolean_takes_true_or_false_only(client, url, body, key):
    r = client.post(url, json=body)
    assert r.status_code == 422, r.text
    assert any(e["key"] == key and "boolean" in e["message"] for e in r.json()["detail"]), r.json()


def test_preset_and_config_are_exclusive_in_the_schema_and_the_answer(client):
    schema = client.get("/openapi.json").json()
    run_request = schema["components"]["schemas"]["RunRequest"]
    validator = jsonschema_rs.validator_for({**run_request, "$defs": {}})
    for valid in ({"preset": "sim3"}, {"preset": "sim3", "overrides": {"duration": 1}}, {"config": {"duration": 1}},
                  {}, *run_request["examples"]):
        assert validator.is_valid(valid), valid             # every body the server takes, the schema takes
    for both in ({"preset": "sim3", "config": {}}, {"overrides": {}, "config": {}}):
        assert not validator.is_valid(both), both
        r = client.post("/api/runs", json=both)
        assert r.status_code == 422 and r.json()["detail"][0]["key"] == "config"
        assert "not both" in r.json()["detail"][0]["message"]


@pytest.mark.parametrize("query, key", [("rate=0", "rate"), ("rate=-5", "rate"), ("rate=1000", "rate"),
                                        ("rate=abc", "rate"), ("rate=nan", "rate"), ("peaks=maybe", "peaks")])
def test_a_stream_with_a_bad_query_is_told_so_not_refused_as_cross_site(server, query, key):
    url = f"ws://127.0.0.1:{server.port}/api/runs/nosuch/stream?{query}"
    with ws_connect(url) as ws:                          # the handshake succeeds: no 403
        msg = json.loads(ws.recv(timeout=10))
        with pytest.raises(Exception):
            ws.recv(timeout=10)
    assert msg["type"] == "error" and msg["key"] == key and "allowed" in msg["message"]
    assert ws.close_code == 4422 and ws.close_reason.startswith(f"{key} = ")
    # a foreign page is still refused before the handshake
    with pytest.raises(InvalidStatus) as err:
        ws_connect(url, origin="http://evil.example").close()
    assert err.value.response.status_code == 403


def test_a_good_rate_still_streams(server):
    with ws_connect(f"ws://127.0.0.1:{server.port}/api/runs/nosuch/stream?rate=5&peaks=true") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "error"
    assert ws.close_code == 4404                          # the unknown run, not the query


def test_an_https_origin_is_not_this_http_servers(server):
    body = {"preset": "sim3", "overrides": {"duration": 0.05}}
    r = server.http.post("/api/runs", json=body, headers={"Origin": f"https://127.0.0.1:{server.port}"})
    assert r.status_code == 403 and "cross-site" in r.json()["detail"]
    assert f"http://127.0.0.1:{server.port}" in r.json()["detail"]
    with pytest.raises(InvalidStatus) as err:
        ws_connect(f"ws://127.0.0.1:{server.port}/api/runs/x/stream",
                   origin=f"https://127.0.0.1:{server.port}").close()
    assert err.value.response.status_code == 403
    r = server.http.post("/api/runs", json=body, headers={"Origin": f"http://127.0.0.1:{server.port}"})
    assert r.status_code == 201, r.text
    server.wait_for(r.json()["id"])


def _results(folder):
    store = ResultsStore(folder / "results.parquet", {"compensator.alpha": pa.float64()}, {"spec": {"preset": "sim3"}})
    store.add({"key": "k0", "state": "completed", "compensator.alpha": 10.0})
    store.flush()


@pytest.mark.parametrize("link", ["folder", "results"])
def test_a_symlinked_campaign_is_refused_and_nothing_is_written_through_it(client, tmp_path, link):
    target = tmp_path / "elsewhere"
    target.mkdir()
    _results(target)
    before = sorted(p.name for p in target.iterdir())
    campaigns = client.folder / "campaigns"
    campaigns.mkdir(exist_ok=True)
    name = f"linked-{link}"
    if link == "folder":
        (campaigns / name).symlink_to(target, target_is_directory=True)
    else:
        (campaigns / name).mkdir()
        (campaigns / name / "results.parquet").symlink_to(target / "results.parquet")
    for path in (f"/api/campaigns/{name}", f"/api/campaigns/{name}/report",
                 f"/api/campaigns/{name}/files/results.parquet"):
        r = client.get(path)
        assert r.status_code == 403, (path, r.text)
        assert "symbolic link" in r.json()["detail"]
    listed = {c["id"]: c for c in client.get("/api/campaigns").json()}
    assert listed[name]["state"] == "unreadable" and "symbolic link" in listed[name]["reason"]
    assert sorted(p.name for p in target.iterdir()) == before      # no report written into the target


def test_a_real_campaign_folder_is_still_read(client):
    folder = client.folder / "campaigns" / "real-one"
    folder.mkdir(parents=True)
    _results(folder)
    r = client.get("/api/campaigns/real-one")
    assert r.status_code == 200 and r.json()["state"] == "completed"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_web_viewer_answers_any_host_and_its_data_only_this_servers_pages():
    """As docs/server.md says: the web viewer's port (Rerun's own server)
    serves its static page under any Host; the data is on the gRPC port,
    whose CORS lets only the pages of this server's names read it."""
    grpc, web = _free_port(), _free_port()
    ours = f"http://127.0.0.1:{web}"
    viewer = Viewer("127.0.0.1", grpc, web, cors_origins=(ours,)).start()
    try:
        page = httpx.get(f"http://127.0.0.1:{web}/", headers={"Host": "evil.example"})
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        proxy = f"http://127.0.0.1:{grpc}/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
        for origin, allowed in (("http://evil.example", False), (ours, True)):
            r = httpx.options(proxy, headers={"Origin": origin, "Access-Control-Request-Method": "POST"})
            assert (r.headers.get("access-control-allow-origin") == origin) is allowed, (origin, r.headers)
    finally:
        viewer.stop()
