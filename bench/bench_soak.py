"""Does a long-running server stay within bounds?  A soak benchmark, not a test.

    python bench/bench_soak.py [--runs 200] [--clients 4] [--duration 0.05] [--no-viewer]
                               [--replays 20] [--replay-speed 10]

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

Then (with the viewer) ``--replays`` rounds of replays of one sim3
recording of 2 s, each round as the issue's probe (40 replays at speed 0.01
until a restart) would push it: three replays at the slowest speed the
server allows (``--min-replay-speed``, 0.1) asked for at once -- the third
must be refused (429, ``--max-replays`` 2) -- both stopped with
``POST /api/replays/{id}/stop``, then one at ``--replay-speed`` to its end.
After each round the same figures are read; printed: the first 5 rounds'
median, the last 5 rounds', the maximum, and the answers counted.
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
    ap.add_argument("--replays", type=int, default=20, help="rounds of replays after the runs (0: none)")
    ap.add_argument("--replay-speed", type=float, default=10.0, help="speed of each round's replay to its end")
    args = ap.parse_args()
    if args.no_viewer:
        args.replays = 0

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
            replays, answers = soak_replays(http, proc.pid, args.replays, args.replay_speed)
        finally:
            http.close()
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()

    if rows:
        print_runs(args, rows, settled)
    if replays:
        print_replays(args, replays, answers)
    return 0


def soak_replays(http: httpx.Client, pid: int, rounds: int, speed: float) -> tuple[list[dict], dict]:
    """``rounds`` rounds of replays (module docstring); the figures after each
    round and the answers counted."""
    rows, answers = [], {}
    if rounds <= 0:
        return rows, answers
    r = http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 2.0}})
    r.raise_for_status()
    while (run := http.get(f"/api/runs/{r.json()['id']}").json())["state"] in ("created", "running"):
        time.sleep(0.05)
    rec = run["recording_id"]
    rows.append({**proc_figures(pid), "viewer_mb": viewer_rss_mb(pid), "round": 0})
    t0 = time.monotonic()
    for i in range(rounds):
        started = []
        for _ in range(3):
            a = http.post(f"/api/recordings/{rec}/replay", json={"speed": 0.1})
            answers[a.status_code] = answers.get(a.status_code, 0) + 1
            if a.status_code == 202:
                started.append(a.json()["replay_id"])
        for replay_id in started:
            stopped = http.post(f"/api/replays/{replay_id}/stop").json()["state"]
            answers[f"stop: {stopped}"] = answers.get(f"stop: {stopped}", 0) + 1
        a = http.post(f"/api/recordings/{rec}/replay", json={"speed": speed})
        a.raise_for_status()
        while (state := next(x for x in http.get("/api/replays").json()
                             if x["replay_id"] == a.json()["replay_id"])["state"]) == "replaying":
            time.sleep(0.05)
        answers[f"end: {state}"] = answers.get(f"end: {state}", 0) + 1
        rows.append({**proc_figures(pid), "viewer_mb": viewer_rss_mb(pid), "round": i + 1})
        if (i + 1) % 5 == 0:
            print(f"  {i + 1} replay rounds, {time.monotonic() - t0:.0f} s: {rows[-1]}", flush=True)
    answers["listed"] = len(http.get("/api/replays").json())
    return rows, answers


FIGURES = (("rss_mb", "server RSS, MB"), ("threads", "server threads"), ("fds", "server open fds"),
           ("viewer_mb", "viewer RSS, MB"))


def _first_and_last(first: list[dict], last: list[dict]):
    """(key, label, median of the first rows, median of the last) for each figure of both tables."""
    for key, label in FIGURES:
        yield key, label, statistics.median(r[key] for r in first), statistics.median(r[key] for r in last)


def print_replays(args, rows: list[dict], answers: dict) -> None:
    before, rounds = rows[0], rows[1:]
    first, last = rounds[:5], rounds[-5:]
    print(f"\n{len(rounds)} replay rounds (3 asked at speed 0.1 at once, those accepted stopped, one at "
          f"{args.replay_speed:g} to its end) of a 2 s sim3 recording; {os.cpu_count()} CPUs\n")
    head = f"{'figure':<22} {'before':>9} {'first 5':>9} {'last 5':>9} {'max':>9} {'last/first':>10}"
    print(head)
    print("-" * len(head))
    for key, label, a, b in _first_and_last(first, last):
        print(f"{label:<22} {before[key]:9.1f} {a:9.1f} {b:9.1f} {max(r[key] for r in rounds):9.1f} "
              f"{b / a if a else float('nan'):10.3f}")
    print(f"\nanswers: {answers}")
    print("series (round: threads, fds, RSS MB): " + ", ".join(
        f"{r['round']}: {r['threads']}, {r['fds']}, {r['rss_mb']:.0f}" for r in rows if r["round"] in (0, 1, 5, 10, 15, 20)))


def print_runs(args, rows: list[dict], settled: dict) -> None:
    first, last = rows[:20], rows[-20:]
    print(f"\n{args.runs} sim3 runs of {args.duration:g} s, {args.clients} stream clients each, Rerun viewer "
          f"{'off' if args.no_viewer else 'on'}; {os.cpu_count()} CPUs\n")
    head = f"{'figure':<22} {'first 20':>9} {'last 20':>9} {'median':>9} {'max':>9} {'last/first':>10}"
    print(head)
    print("-" * len(head))
    for key, label, a, b in _first_and_last(first, last):
        print(f"{label:<22} {a:9.1f} {b:9.1f} {statistics.median(r[key] for r in rows):9.1f} "
              f"{max(r[key] for r in rows):9.1f} {b / a if a else float('nan'):10.3f}")
    print(f"\nsettled 2 s after the last run: {settled}")
    print(f"goal: threads within +5 of the first 20 runs' ({'met' if settled['threads'] <= statistics.median(r['threads'] for r in first) + 5 else 'NOT met'}), "
          f"RSS within +10 % ({'met' if settled['rss_mb'] <= 1.1 * statistics.median(r['rss_mb'] for r in first) else 'NOT met'})")


if __name__ == "__main__":
    sys.exit(main())
