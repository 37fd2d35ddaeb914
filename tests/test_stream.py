"""The live stream's limits (item 2): at most --max-stream-clients clients,
the others told why; the clients share a fixed message rate; peaks of
each window on request.  Against a real ``eadc serve``."""
from __future__ import annotations

import json
import time

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect as ws_connect

from server.services import Services
from server.services.runs import STREAM_SHARE_HZ, TooManyClients
from server.settings import Settings

LONG = {"preset": "sim3", "overrides": {"mode": "realtime", "duration": 60}}


@pytest.fixture(scope="module")
def server(serve):
    return serve("--max-stream-clients", "2")


@pytest.fixture
def live(server):
    r = server.http.post("/api/runs", json=LONG)
    assert r.status_code == 201, r.text
    run = r.json()
    yield run
    server.http.post(f"/api/runs/{run['id']}/stop")


def stream_url(server, run_id, query="rate=20"):
    return f"ws://127.0.0.1:{server.port}/api/runs/{run_id}/stream?{query}"


def first(ws, kind: str) -> dict:
    while True:
        msg = json.loads(ws.recv(timeout=10))
        if msg["type"] == kind:
            return msg


def stepping(ws, timeout: float = 30.0) -> dict:
    """The first samples message from a step of the run on: a run just
    started may send samples before its first step (its kernels still
    loading on a loaded machine), with last_step 0."""
    deadline = time.monotonic() + timeout
    while True:
        msg = first(ws, "samples")
        if msg["last_step"] > 0 or time.monotonic() > deadline:
            return msg


@pytest.mark.slow
def test_a_client_over_the_limit_is_told_why_and_a_freed_seat_is_reused(server, live):
    url = stream_url(server, live["id"])
    with ws_connect(url) as a, ws_connect(url) as b:
        first(a, "status"), first(b, "status")
        assert server.http.get("/api/health").json()["stream_clients"] == 2
        with ws_connect(url) as c:
            msg = json.loads(c.recv(timeout=10))
            assert msg["type"] == "error"
            assert "too many stream clients" in msg["message"] and "--max-stream-clients 2" in msg["message"]
            with pytest.raises(ConnectionClosed) as closed:
                c.recv(timeout=10)
            assert closed.value.rcvd.code == 1013 and "too many stream clients" in closed.value.rcvd.reason
        assert stepping(a)["last_step"] > 0                    # the two seated clients go on
    deadline = time.monotonic() + 10                          # their seats are given back
    while server.http.get("/api/health").json()["stream_clients"] and time.monotonic() < deadline:
        time.sleep(0.05)
    with ws_connect(url) as d:
        assert first(d, "samples")["every"] == 2


@pytest.mark.slow
def test_peaks_of_every_window_on_request(server, live):
    with ws_connect(stream_url(server, live["id"], "rate=20&peaks=true")) as ws:
        msg = first(ws, "samples")
        while len(msg["t"]) < 5:
            msg = first(ws, "samples")
    assert set(msg["min"]) == set(msg["max"]) >= {"d", "r", "y", "F", "tau_hat", "lateness", "rtt"}
    for name in ("d", "r", "y", "tau_hat"):
        for lo, v, hi in zip(msg["min"][name], msg[name], msg["max"][name]):
            assert lo <= v <= hi, name
    # windows of 2 steps at dt = 1 ms: y moves within a window, so max > min somewhere
    assert any(hi > lo for lo, hi in zip(msg["min"]["y"], msg["max"]["y"]))


def test_the_clients_share_a_fixed_message_rate():
    runs = Services.build(Settings(max_stream_clients=4, viewer=False)).runs
    budget = STREAM_SHARE_HZ * 4
    seats = []
    for n in range(1, 5):
        seats.append(runs.stream_seat())
        seats[-1].__enter__()
        assert runs.stream_rate(100.0) == min(100.0, budget / n)
        assert runs.stream_rate(5.0) == 5.0                       # nobody gets more than asked
        assert n * runs.stream_rate(100.0) <= budget
    with pytest.raises(TooManyClients):
        with runs.stream_seat():
            pass
    for seat in seats:
        seat.__exit__(None, None, None)
    assert runs.stream_clients == 0
