"""Does serving a live run slow the loop?  A benchmark, not a test.

    python bench/bench_server.py [--clients 4] [--poll-hz 50] [--rate 20] [--duration 10] [--no-viewer] [--repeat 1]
                                 [--max-stream-clients 8] [--max-body-kb 256] [--smoke]

    python bench/bench_server.py --clients 100 --rate 100      # issue: 100 clients at 100 Hz, 8 seated
    python bench/bench_server.py --clients 100 --rate 100 --max-stream-clients 100   # the same without a limit
    python bench/bench_server.py --smoke                       # 1 s runs: does the bench work (no figures)

Runs the realtime case1 preset (dt = 0.1 ms, 100,000 steps in 10 s) three ways,
in this order, and prints one table:

  engine alone   ``python -m engine.cli run --preset case1 --mode realtime``: no server at all;
  server, idle   the same run started over REST on ``eadc serve`` (with the Rerun viewer and the
                 run's live Rerun logging, unless --no-viewer), nobody watching;
  server, load   the same again while ``--clients`` WebSocket clients stream it (``--rate``, 20 Hz) and a
                 poller sends ``GET /api/runs/{id}`` ``--poll-hz`` times a second.

Measured: the loop's overrun fraction and lateness p99 (the run's own metrics),
the API latency p50/p99 of the polled GET, and the delay from a step in the loop
to its sample reaching a client, from each samples message's ``step_wall`` (the
wall clock at which the loop ran its newest step): for that newest sample, and
for every sample of the message (older ones waited in the stream's buffer for
the next push).  The goals (issue 3): overrun fraction under load within 0.1
percentage points of the unloaded run, delay p99 under 100 ms.  Clients over
the server's --max-stream-clients are refused (1013) and counted.

Last, ``GET /api/health`` polled at 50 Hz with nothing else going on, then
while start requests with bodies just under the cap (--max-body-kb, a config
refused 422 after validating all of it) are posted back to back: validation runs in a thread,
so the health answers should not stall (the issue measured 1.7-2.5 s).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.asyncio.client import connect as ws_connect

REPO = Path(__file__).resolve().parents[1]
DT = 1e-4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def engine_alone(duration: float, out: Path) -> dict:
    p = subprocess.run([sys.executable, "-m", "engine.cli", "run", "--preset", "case1", "--mode", "realtime",
                        "--set", f"duration={duration}", "--out", str(out), "--json", "--quiet"],
                       cwd=REPO, capture_output=True, text=True, timeout=duration * 5 + 60)
    result = json.loads(p.stdout.strip().splitlines()[-1])
    return {"state": result["state"], **result["metrics"]}


class Server:
    def __init__(self, recordings: Path, viewer: bool, max_clients: int = 8, max_body_kb: int = 256):
        self.port = free_port()
        cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port), "--recordings", str(recordings),
               "--max-stream-clients", str(max_clients), "--max-body-kb", str(max_body_kb)]
        cmd += ["--grpc-port", str(free_port()), "--web-port", str(free_port())] if viewer else ["--no-viewer"]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.url = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=30)
        deadline = time.monotonic() + 60
        while True:
            try:
                self.health = self.http.get("/api/health").json()
                break
            except httpx.TransportError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"eadc serve did not start: {self.proc.stdout.read()}")
                time.sleep(0.2)

    def start(self, duration: float) -> str:
        r = self.http.post("/api/runs", json={"preset": "case1", "overrides": {"mode": "realtime",
                                                                               "duration": duration}})
        r.raise_for_status()
        return r.json()["id"]

    def wait(self, run_id: str) -> dict:
        while (s := self.http.get(f"/api/runs/{run_id}").json())["state"] in ("created", "running"):
            time.sleep(0.5)
        return s

    def close(self) -> None:
        self.http.close()
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def poll(url: str, run_id: str, hz: float, stop: threading.Event, latencies: list) -> None:
    """GET /api/runs/{id} at ``hz``, one keep-alive connection, timing each."""
    with httpx.Client(base_url=url, timeout=10) as http:
        period = 1.0 / hz
        while not stop.is_set():
            t0 = time.perf_counter()
            http.get(f"/api/runs/{run_id}").raise_for_status()
            latencies.append(time.perf_counter() - t0)
            stop.wait(max(0.0, period - (time.perf_counter() - t0)))


async def client(url: str, newest: list, every: list, counts: dict) -> None:
    async with ws_connect(url, max_size=None, open_timeout=60) as ws:
        async for raw in ws:
            now = time.time()
            msg = json.loads(raw)
            if msg["type"] == "error":        # over --max-stream-clients: refused, and told so
                counts["refused"] += 1
                return
            if msg["type"] != "samples":
                continue
            newest.append(now - msg["step_wall"])
            every.extend(now - (msg["step_wall"] - (msg["last_t"] - t)) for t in msg["t"])
            counts["messages"] += 1
            counts["samples"] += len(msg["t"])
            counts["lost"] += msg["lost"]


def loaded(server: Server, duration: float, clients: int, poll_hz: float, rate: float = 20.0) -> dict:
    run_id = server.start(duration)
    latencies: list[float] = []
    stop = threading.Event()
    poller = threading.Thread(target=poll, args=(server.url, run_id, poll_hz, stop, latencies))
    poller.start()
    newest: list[float] = []
    every: list[float] = []
    counts = {"messages": 0, "samples": 0, "lost": 0, "refused": 0}
    ws_url = f"ws://127.0.0.1:{server.port}/api/runs/{run_id}/stream?rate={rate:g}"

    async def all_clients():
        await asyncio.gather(*(client(ws_url, newest, every, counts) for _ in range(clients)))

    try:
        asyncio.run(all_clients())        # the stream closes when the run ends
    finally:
        stop.set()
        poller.join()
    status = server.wait(run_id)
    return {"state": status["state"], **status["metrics"], "api_p50_ms": pct(latencies, 50) * 1e3,
            "api_p99_ms": pct(latencies, 99) * 1e3, "api_n": len(latencies),
            "delay_newest_p50_ms": pct(newest, 50) * 1e3, "delay_newest_p99_ms": pct(newest, 99) * 1e3,
            "delay_p50_ms": pct(every, 50) * 1e3, "delay_p99_ms": pct(every, 99) * 1e3,
            "delay_max_ms": max(every, default=float("nan")) * 1e3, **counts}


def health_under_big_bodies(server: Server, seconds: float, max_body_kb: int) -> dict:
    """/api/health latency at 50 Hz, alone and while start requests just
    under the body cap are posted."""
    entries = int(max_body_kb * 1024 * 0.95 / 38)   # one schedule entry is about 38 bytes of JSON
    schedule = [{"t": i * 1e-3, "tau": 0.02, "k": 1.0} for i in range(entries)]
    schedule[-1]["tau"] = -1.0                      # refused, after validating the whole list
    body = json.dumps({"preset": "sim3", "overrides": {"rig": {"kind": "first-order", "schedule": schedule}}})
    out = {"body_kb": len(body) / 1024}
    for phase in ("alone", "bodies"):
        stop, latencies, posted = threading.Event(), [], []
        poller = threading.Thread(target=poll_health, args=(server.url, 50.0, stop, latencies))

        def post():
            with httpx.Client(base_url=server.url, timeout=60) as http:
                while not stop.is_set():
                    r = http.post("/api/runs", content=body, headers={"Content-Type": "application/json"})
                    posted.append(r.status_code)
        poster = threading.Thread(target=post) if phase == "bodies" else None
        poller.start()
        if poster:
            poster.start()
        time.sleep(seconds)
        stop.set()
        poller.join()
        if poster:
            poster.join()
        out[phase] = {"p50_ms": pct(latencies, 50) * 1e3, "p99_ms": pct(latencies, 99) * 1e3,
                      "max_ms": max(latencies, default=float("nan")) * 1e3, "n": len(latencies),
                      "posted": len(posted), "codes": sorted(set(posted))}
    return out


def poll_health(url: str, hz: float, stop: threading.Event, latencies: list) -> None:
    with httpx.Client(base_url=url, timeout=30) as http:
        while not stop.is_set():
            t0 = time.perf_counter()
            http.get("/api/health").raise_for_status()
            latencies.append(time.perf_counter() - t0)
            stop.wait(max(0.0, 1.0 / hz - (time.perf_counter() - t0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--poll-hz", type=float, default=50.0)
    ap.add_argument("--rate", type=float, default=20.0, help="stream messages per second (the ?rate= of each client)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated (= wall) seconds per run")
    ap.add_argument("--no-viewer", action="store_true", help="serve without the Rerun viewer")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--max-stream-clients", type=int, default=8, help="the server's limit (eadc serve's default 8)")
    ap.add_argument("--max-body-kb", type=int, default=256, help="the server's body cap (eadc serve's default 256)")
    ap.add_argument("--smoke", action="store_true", help="1 s runs, 2 s health phases: proves the bench runs")
    args = ap.parse_args()
    if args.smoke:
        args.duration, args.repeat = 1.0, 1

    viewer = not args.no_viewer
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            rows.append(("engine alone", engine_alone(args.duration, Path(tmp))))
            server = Server(Path(tmp), viewer, args.max_stream_clients, args.max_body_kb)
            try:
                idle = server.wait(server.start(args.duration))
                rows.append(("server, idle", {"state": idle["state"], **idle["metrics"]}))
                rows.append(("server, load", loaded(server, args.duration, args.clients, args.poll_hz, args.rate)))
                if i == args.repeat - 1:
                    stall = health_under_big_bodies(server, 2.0 if args.smoke else 10.0, args.max_body_kb)
            finally:
                server.close()

    print(f"\nrealtime case1, dt = {DT * 1e3:g} ms, {args.duration:g} s per run; {os.cpu_count()} CPUs; "
          f"Rerun viewer {'on' if viewer else 'off'}; load = {args.clients} WebSocket clients at {args.rate:g} Hz "
          f"(--max-stream-clients {args.max_stream_clients}) + GET /api/runs/{{id}} at {args.poll_hz:g} Hz"
          f"{'; SMOKE: 1 s runs, the figures mean nothing' if args.smoke else ''}\n")
    head = f"{'run':<14} {'state':<10} {'overruns %':>10} {'late p99 us':>11} {'API p50 ms':>10} " \
           f"{'API p99 ms':>10} {'delay p50 ms':>12} {'delay p99 ms':>12} {'newest p99':>10} {'lost':>5} {'refused':>7}"
    print(head)
    print("-" * len(head))

    def f(v, spec):
        return "-" if v is None or v != v else format(v, spec)

    for name, m in rows:
        print(f"{name:<14} {m['state']:<10} {f(m.get('overrun_pct'), '10.3f')} {f(m.get('lateness_p99_us'), '11.1f')} "
              f"{f(m.get('api_p50_ms'), '10.2f')} {f(m.get('api_p99_ms'), '10.2f')} "
              f"{f(m.get('delay_p50_ms'), '12.1f')} {f(m.get('delay_p99_ms'), '12.1f')} "
              f"{f(m.get('delay_newest_p99_ms'), '10.1f')} {m.get('lost', '-'):>5} {m.get('refused', '-'):>7}")
    load = [m for n, m in rows if n == "server, load"]
    base = [m for n, m in rows if n == "engine alone"]
    if load and base:
        d = statistics.mean(m["overrun_pct"] for m in load) - statistics.mean(m["overrun_pct"] for m in base)
        p99 = max(m["delay_p99_ms"] for m in load)
        print(f"\noverrun fraction, load - engine alone: {d:+.3f} percentage points (goal <= +0.1)"
              f"\nloop-to-client delay p99, every sample: {p99:.1f} ms (goal < 100 ms); "
              f"{sum(m['messages'] for m in load)} samples messages, "
              f"{sum(m['samples'] for m in load)} samples to {args.clients} clients "
              f"({sum(m['refused'] for m in load)} refused over --max-stream-clients {args.max_stream_clients})")
    print("\nGET /api/health at 50 Hz (ms)    p50     p99     max      n")
    for phase, label in (("alone", "alone"), ("bodies", f"with {stall['body_kb']:.0f} kB bodies posted")):
        h = stall[phase]
        extra = f"   ({h['posted']} bodies posted, answers {h['codes']})" if phase == "bodies" else ""
        print(f"  {label:<28} {h['p50_ms']:6.2f}  {h['p99_ms']:6.2f}  {h['max_ms']:6.1f}  {h['n']:5d}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
