"""A server that runs for weeks (item 2): 200 short runs back to back on a
real ``eadc serve`` with the Rerun viewer on (the default), each watched by
a WebSocket client, leave the server's threads within +5 of their count
after the first 20 runs and its resident memory within 0.25 MB a run of
its size then.  (Before: +4 threads and about 1.3 MB per run, never freed;
a finished run holding its 27 MB ring failed it at once.)  Measured on a
quiet machine, 20 -> 200 runs: 322.7 -> 353.5 MB with the viewer, about
0.17 MB a run, at the same rate on main 2be13ed; 257 -> 271 MB without it,
not monotone.  What stays is on the Rerun logging side, and is left to
bench/bench_soak.py to follow.  The longer measurement,
with 4 clients a run and the file descriptors, is bench/bench_soak.py."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from websockets.sync.client import connect as ws_connect

from support.serving import Server, free_port

# 200 runs with the viewer.  Not alone: what it measures (the server's own threads and
# memory) does not depend on the load beside it, and it is no realtime test
pytestmark = pytest.mark.slow

RUNS, WARM = 200, 20
MAX_MB_PER_RUN = 0.25
SHORT = {"preset": "sim3", "overrides": {"duration": 0.05}}


def threads_and_rss(pid: int) -> tuple[int, int]:
    """(threads, resident kB) of a process, from /proc."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    return int(fields["Threads"]), int(fields["VmRSS"].split()[0])


def settled(pid: int) -> tuple[int, int]:
    """Threads and RSS once the last runs' loggers have freed their streams
    (they do so in their own threads, after the run): the thread count has
    not fallen for a second, or 20 s have passed."""
    best, since = threads_and_rss(pid), time.monotonic()
    end = since + 20.0
    while time.monotonic() < min(end, since + 1.0):
        time.sleep(0.1)
        now = threads_and_rss(pid)
        if now[0] < best[0]:
            since = time.monotonic()
        best = min(best, now)
    return best


def one_run(srv: Server) -> str:
    r = srv.http.post("/api/runs", json=SHORT)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    with ws_connect(f"ws://127.0.0.1:{srv.port}/api/runs/{run_id}/stream?rate=50", open_timeout=10) as ws:
        while True:       # to its end: the stream closes once the run is done
            try:
                json.loads(ws.recv(timeout=30))
            except Exception:
                break
    assert srv.wait_for(run_id)["state"] == "completed"
    return run_id


def test_200_runs_with_the_viewer_leave_threads_and_memory_flat(tmp_path):
    srv = Server(tmp_path / "recordings", "--grpc-port", str(free_port()), "--web-port", str(free_port()),
                 viewer=True)
    try:
        assert srv.http.get("/api/health").json()["viewer"] is not None
        pid = srv.proc.pid
        for _ in range(WARM):
            one_run(srv)
        threads0, rss0 = settled(pid)
        for _ in range(RUNS - WARM):
            one_run(srv)
        threads, rss = settled(pid)
        assert len(list((tmp_path / "recordings").glob("*.mcap"))) == RUNS
    finally:
        srv.close()
    assert threads <= threads0 + 5, f"threads {threads0} after {WARM} runs, {threads} after {RUNS}"
    per_run = (rss - rss0) / 1024 / (RUNS - WARM)
    assert per_run <= MAX_MB_PER_RUN, (f"RSS {rss0 / 1024:.0f} MB after {WARM} runs, {rss / 1024:.0f} MB after "
                                       f"{RUNS}: {per_run:.2f} MB a run")
