"""Hostile pages and hostile bodies against a real ``eadc serve`` (issue
"a lab server that runs for weeks", items 4 and 6): DNS rebinding (a
foreign Host), cross-site requests (a foreign Origin, bodiless form
POSTs, WebSockets), bodies above the cap and large values echoed in a 422.
Every refusal must leave nothing behind: no run, no file."""
from __future__ import annotations

import json
import socket
import time

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from support.serving import Server
from server.guard import same_origin, split_host

LONG_SIM3 = {"preset": "sim3", "overrides": {"mode": "realtime", "duration": 60}}


@pytest.fixture(scope="module")
def server(serve):
    return serve("--max-body-kb", "64")


def nothing_started(server: Server, recordings_before: set) -> bool:
    return (server.http.get("/api/health").json()["active_run"] is None
            and {r["id"] for r in server.http.get("/api/recordings").json()} == recordings_before)


def recordings(server: Server) -> set:
    return {r["id"] for r in server.http.get("/api/recordings").json()}


@pytest.mark.slow
def test_a_foreign_host_gets_421_and_starts_nothing(server):
    """DNS rebinding: evil.example resolves to 127.0.0.1, its page sends
    requests that carry Host: evil.example."""
    before = recordings(server)
    r = server.http.get("/api/health", headers={"Host": "evil.example"})
    assert r.status_code == 421
    assert "'evil.example'" in r.json()["detail"] and "--allowed-host evil.example" in r.json()["detail"]
    for method, path, body in (("POST", "/api/runs", {"preset": "sim3"}), ("GET", "/api/recordings", None),
                               ("DELETE", "/api/recordings/x", None)):
        r = server.http.request(method, path, json=body, headers={"Host": f"evil.example:{server.port}"})
        assert r.status_code == 421, (method, path)
    sock = socket.create_connection(("127.0.0.1", server.port))     # evil.example "resolves" here
    with pytest.raises(InvalidStatus) as err:
        ws_connect(f"ws://evil.example:{server.port}/api/runs/x/stream", sock=sock).close()
    assert err.value.response.status_code == 421
    assert nothing_started(server, before)


@pytest.mark.parametrize("host", ["localhost", "127.0.0.1", "[::1]", "LOCALHOST", "localhost."])
def test_the_loopback_names_are_always_answered(server, host):
    r = server.http.get("/api/health", headers={"Host": f"{host}:{server.port}"})
    assert r.status_code == 200, r.text


@pytest.mark.slow
def test_a_cross_site_page_can_neither_start_nor_stop_a_run(server):
    """A page of another origin: its fetch, and its HTML form (a POST with
    no body, or form-encoded), are refused; the same request without an
    Origin (curl) or from the server's own page goes through."""
    before = recordings(server)
    evil = {"Origin": "http://evil.example"}
    r = server.http.post("/api/runs", json={"preset": "sim3"}, headers=evil)
    assert r.status_code == 403 and "http://evil.example" in r.json()["detail"]
    form = {**evil, "Content-Type": "application/x-www-form-urlencoded"}
    assert server.http.post("/api/runs", content=b"preset=sim3", headers=form).status_code == 403
    for origin in ("null", f"http://127.0.0.1:{server.port + 1}", f"http://localhost:{server.port}"):
        # another port or name: another origin
        r = server.http.post("/api/runs", json={"preset": "sim3"}, headers={"Origin": origin})
        assert r.status_code == 403, origin
    assert nothing_started(server, before)

    own = {"Origin": f"http://127.0.0.1:{server.port}"}
    r = server.http.post("/api/runs", json=LONG_SIM3, headers=own)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    try:
        # the bodiless POSTs a cross-site form can send
        for path in (f"/api/runs/{run_id}/stop", f"/api/recordings/{run_id}/replay"):
            assert server.http.post(path, headers=evil).status_code == 403, path
            assert server.http.post(path, headers=form, content=b"").status_code == 403, path
        assert server.http.delete(f"/api/recordings/{run_id}", headers=evil).status_code == 403
        assert server.http.get(f"/api/runs/{run_id}").json()["state"] == "running"
        assert server.http.get(f"/api/runs/{run_id}", headers=evil).status_code == 200   # reading is open
    finally:
        r = server.http.post(f"/api/runs/{run_id}/stop")          # curl: no Origin
    assert r.status_code == 200 and r.json()["state"] == "stopped"


def test_a_cross_site_page_cannot_open_the_live_stream(server):
    url = f"ws://127.0.0.1:{server.port}/api/runs/nope/stream"
    with pytest.raises(InvalidStatus) as err:
        ws_connect(url, origin="http://evil.example").close()
    assert err.value.response.status_code == 403
    assert b"cross-site" in err.value.response.body
    for origin in (f"http://127.0.0.1:{server.port}", None):     # its own page; a script
        with ws_connect(url, origin=origin) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "error"   # accepted: the run is unknown


def test_a_body_above_the_cap_is_refused_before_it_is_read(server):
    """Content-Length 300 MB, nothing sent after the headers: the answer
    comes at once (the body is never waited for)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(b"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 300000000\r\n\r\n{\"preset\": ")
        answer = b""
        while chunk := s.recv(65536):        # the server closes the connection after its answer
            answer += chunk
    head, _, body = answer.decode().partition("\r\n\r\n")
    assert head.startswith("HTTP/1.1 413")
    detail = json.loads(body)["detail"]
    assert "300000000 bytes" in detail and "65536 bytes" in detail and "--max-body-kb 64" in detail


def test_a_chunked_body_above_the_cap_is_refused_and_one_below_is_read(server):
    def chunks(n):
        yield b'{"preset": "sim3", "overrides": {"rig": {"seed": 1}}, "junk": "'
        for _ in range(n):
            yield b"x" * 1024
        yield b'"}'

    r = server.http.post("/api/runs", content=chunks(100), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "65536 bytes" in r.json()["detail"]
    r = server.http.post("/api/runs", content=chunks(10), headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["key"] == "junk"   # read whole, and refused for its key


def test_a_422_does_not_echo_a_large_value(server):
    big = "x" * 60_000
    r = server.http.post("/api/runs", json={"preset": big})
    assert r.status_code == 422 and len(r.content) < 2000
    (e,) = r.json()["detail"]
    assert e["key"] == "preset" and e["value"].startswith('"xxx') and "truncated: 60002 characters" in e["value"]
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"rig": {"schedule": [[1.0] * 5000]}}})
    assert r.status_code == 422 and len(r.content) < 20_000
    assert all(len(json.dumps(e["value"])) < 300 for e in r.json()["detail"])
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"y" * 50_000: 1}})
    assert r.status_code == 422 and len(r.content) < 2000


@pytest.mark.slow
def test_allowed_host_and_a_wide_bind(tmp_path):
    """--allowed-host NAME adds a name; loopback names stay; anything else is 421."""
    srv = Server(tmp_path, "--allowed-host", "Rig-PC.lab.example")
    try:
        ok = srv.http.get("/api/health", headers={"Host": f"rig-pc.lab.example:{srv.port}"})
        assert ok.status_code == 200
        assert srv.http.get("/api/health", headers={"Host": "other.lab.example"}).status_code == 421
        assert srv.http.get("/api/health").status_code == 200
    finally:
        srv.close()


def test_a_wide_bind_answers_to_this_machines_names_and_addresses():
    from server.guard import host_names, machine_names
    from server.settings import Settings

    names = host_names(Settings(host="0.0.0.0"))
    assert {"localhost", "127.0.0.1", "::1", socket.gethostname().lower()} <= names
    assert machine_names() <= names and "0.0.0.0" not in names and "evil.example" not in names
    assert host_names(Settings(host="127.0.0.1")) == {"localhost", "127.0.0.1", "::1"}
    assert host_names(Settings(host="127.0.0.1", allowed_hosts=("*",))) is None


def test_origin_and_host_parsing():
    assert split_host("Example.org:8000") == ("example.org", 8000)
    assert split_host("[::1]:8000") == ("::1", 8000) and split_host("[::1]") == ("::1", None)
    assert same_origin("http://127.0.0.1:8000", "127.0.0.1:8000")
    assert same_origin("http://lab", "lab:80") and same_origin("https://lab", "lab", "https")
    assert not same_origin("http://lab:8000", "lab:8001")
    assert not same_origin("null", "lab") and not same_origin("file://", "lab")
    assert not same_origin("http://evil.example", "lab")


def test_the_dashboard_page_itself_still_works_with_its_own_origin(server):
    """What the dashboard's fetch sends: its own Origin, on POST and on the stream."""
    own = {"Origin": f"http://127.0.0.1:{server.port}"}
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.2}}, headers=own)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    with ws_connect(f"ws://127.0.0.1:{server.port}/api/runs/{run_id}/stream", origin=own["Origin"]) as ws:
        kinds = set()
        deadline = time.monotonic() + 30
        while "status" not in kinds and time.monotonic() < deadline:
            kinds.add(json.loads(ws.recv(timeout=10))["type"])
    assert server.wait_for(run_id)["state"] == "completed"
    assert httpx.get(f"{server.url}/", headers=own).status_code == 200
