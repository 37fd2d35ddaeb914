"""Does a long-running server stay within bounds?  A soak benchmark, not a test.

    python bench/bench_soak.py [--runs 200] [--clients 4] [--duration 0.05] [--no-viewer]

``eadc serve`` (with the Rerun viewer, its default, unless --no-viewer) runs
``--runs`` sim3 runs of ``--duration`` simulated seconds back to back, each
watched to its end by ``--clients`` WebSocket clients.  After every run the
server process's resident memory, threads and open file descriptors are
read from /proc (and the viewer's resident memory, for information: it
keeps the recordings it was sent, up to its --server-memory-limit).

Printed: the median of each figure over the first 20 runs, over the last 20
and over all, the maximum, and last/first.  The goal (issue "a lab server
that runs for weeks", item 2): threads within +5 and RSS within +10 % of the
first 20 runs' (tests/test_soak.py asserts the same on 200 runs with one
client each).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from websockets.asyncio.client import connect as ws_connect

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_figures(pid: int) -> dict:
    """RSS (MB), threads and open file descriptors of a process."""
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    return {"rss_mb": int(status["VmRSS"].split()[0]) / 1024, "threads": int(status["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def viewer_rss_mb(pid: int) -> float:
    """Resident memory of the server's children (the Rerun viewer), MB."""
    total = 0
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        try:
            total += proc_figures(int(child))["rss_mb"]
        except OSError:
            pass
    return total


async def watch(url: str) -> int:
    """Read a run's stream to its end; the number of samples received."""
    samples = 0
    async with ws_connect(url, max_size=None, open_timeout=30) as ws:
        async for raw in ws:
            msg = json.loads(raw)
            if msg["type"] == "samples":
                samples += len(msg["t"])
            elif msg["type"] == "error":
                raise RuntimeError(msg["message"])
    return samples


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--clients", type=int, default=4, help="WebSocket clients per run")
    ap.add_argument("--duration", type=float, default=0.05, help="simulated seconds per sim3 run")
    ap.add_argument("--no-viewer", action="store_true")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--recordings", tmp]
        cmd += ["--no-viewer"] if args.no_viewer else ["--grpc-port", str(free_port()), "--web-port", str(free_port())]
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60)
        rows = []
        try:
            deadline = time.monotonic() + 90
            while True:
                try:
                    http.get("/api/health").raise_for_status()
                    break
                except httpx.TransportError:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise SystemExit("eadc serve did not start")
                    time.sleep(0.2)
            t0 = time.monotonic()
            for i in range(args.runs):
                r = http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": args.duration}})
                r.raise_for_status()
                run_id = r.json()["id"]
                url = f"ws://127.0.0.1:{port}/api/runs/{run_id}/stream?rate=50"

                async def clients():
                    return await asyncio.gather(*(watch(url) for _ in range(args.clients)))
                asyncio.run(clients())
                while http.get(f"/api/runs/{run_id}").json()["state"] in ("created", "running"):
                    time.sleep(0.01)
                rows.append({**proc_figures(proc.pid), "viewer_mb": viewer_rss_mb(proc.pid)})
                if (i + 1) % 50 == 0:
                    print(f"  {i + 1} runs, {time.monotonic() - t0:.0f} s: {rows[-1]}", flush=True)
            time.sleep(2.0)   # the last loggers free their streams in their own threads
            settled = proc_figures(proc.pid)
        finally:
            http.close()
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()

    first, last = rows[:20], rows[-20:]
    print(f"\n{args.runs} sim3 runs of {args.duration:g} s, {args.clients} stream clients each, Rerun viewer "
          f"{'off' if args.no_viewer else 'on'}; {os.cpu_count()} CPUs\n")
    head = f"{'figure':<22} {'first 20':>9} {'last 20':>9} {'median':>9} {'max':>9} {'last/first':>10}"
    print(head)
    print("-" * len(head))
    for key, label in (("rss_mb", "server RSS, MB"), ("threads", "server threads"), ("fds", "server open fds"),
                       ("viewer_mb", "viewer RSS, MB")):
        a = statistics.median(r[key] for r in first)
        b = statistics.median(r[key] for r in last)
        print(f"{label:<22} {a:9.1f} {b:9.1f} {statistics.median(r[key] for r in rows):9.1f} "
              f"{max(r[key] for r in rows):9.1f} {b / a if a else float('nan'):10.3f}")
    print(f"\nsettled 2 s after the last run: {settled}")
    print(f"goal: threads within +5 of the first 20 runs' ({'met' if settled['threads'] <= statistics.median(r['threads'] for r in first) + 5 else 'NOT met'}), "
          f"RSS within +10 % ({'met' if settled['rss_mb'] <= 1.1 * statistics.median(r['rss_mb'] for r in first) else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
