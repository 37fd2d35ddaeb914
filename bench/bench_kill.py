"""How much of a run does ``kill -9`` of the server lose?  A benchmark, not a test.

    python bench/bench_kill.py [--kills 5] [--seed 1]

For each kill: ``eadc serve --no-viewer`` on a free loopback port, a
realtime sim3 run of 60 s, a random wait of 2-6 s, then the server's status
of the run (its simulated time, twice 0.2 s apart for its pace) and at once
SIGKILL to the server's process group.  The cut recording it leaves is read
back (``engine.recording.summary``): ``lost`` is the simulated time the run
had reached at the kill (the last status, plus the wall time from it to the
kill at the run's pace) minus the simulated time the file holds.

The bound (docs/recording.md): only the chunk still in memory is lost, at
most about ``chunk_seconds`` (1 s of wall time: of simulated time, 1 s at
the run's pace, less where a loaded machine stretches a realtime run).  The reference
measured in the same run is the chunks' own span, from the cut file's
Chunk records read with the stock ``mcap`` stream reader: what one chunk
held, in simulated seconds.  Printed: one row per kill, then the minimum,
median and maximum of ``lost`` beside the median chunk span.
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from engine.recording import RecordingWarning, summary  # noqa: E402


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chunk_spans_s(path: Path) -> list[float]:
    """Simulated seconds each whole Chunk record of a (cut) file spans."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    spans = []
    with path.open("rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    spans.append((rec.message_end_time - rec.message_start_time) / 1e9)
        except Exception:   # the cut: the stream reader raises there, after every whole record
            pass
    return spans


def one_kill(folder: Path, wait_s: float) -> dict:
    port = free_port()
    log = (folder / f"serve-{port}.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(port), "--no-viewer",
         "--recordings", str(folder / "recordings"), "--campaigns", str(folder / "campaigns")],
        cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if http.get("/api/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("eadc serve did not start")
            time.sleep(0.1)
        run = http.post("/api/runs", json={"preset": "sim3", "overrides": {"mode": "realtime", "duration": 60}})
        run.raise_for_status()
        rid = run.json()["id"]
        while http.get(f"/api/runs/{rid}").json()["simulated_s"] < 0.5:   # moving
            time.sleep(0.05)
        time.sleep(wait_s)
        first, first_at = http.get(f"/api/runs/{rid}").json(), time.monotonic()
        time.sleep(0.2)
        status = http.get(f"/api/runs/{rid}").json()
        polled = time.monotonic()
        os.killpg(proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        # the run's own pace (simulated s per wall s: below 1 where a loaded machine stretches it)
        pace = (status["simulated_s"] - first["simulated_s"]) / (polled - first_at)
        proc.wait()
    finally:
        http.close()
        log.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    at_kill = status["simulated_s"] + pace * (killed - polled)
    path = folder / "recordings" / f"{status['recording_id']}.mcap"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        s = summary(path)
    held = s["n_steps"] * (s["config"] or {}).get("dt", 1e-3)
    spans = chunk_spans_s(path)
    return {"at_s": at_kill, "held_s": held, "lost_s": at_kill - held, "chunks": len(spans),
            "span_s": statistics.median(spans) if spans else float("nan"), "pace": pace,
            "lost_wall_s": (at_kill - held) / pace if pace > 0 else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    rows = []
    with tempfile.TemporaryDirectory(prefix="eadc-kill-") as tmp:
        for i in range(args.kills):
            folder = Path(tmp) / f"k{i}"
            folder.mkdir()
            rows.append(one_kill(folder, rng.uniform(2.0, 6.0)))
            r = rows[-1]
            print(f"kill {i + 1}: at {r['at_s']:6.2f} s simulated (pace {r['pace']:.2f}), file holds "
                  f"{r['held_s']:6.2f} s in {r['chunks']} chunks: lost {r['lost_s']:.2f} s simulated, "
                  f"{r['lost_wall_s']:.2f} s of wall time", flush=True)
    lost = [r["lost_s"] for r in rows]
    wall = [r["lost_wall_s"] for r in rows]
    spans = [r["span_s"] for r in rows if r["chunks"]]
    span = statistics.median(spans) if spans else float("nan")
    wall_span = statistics.median(r["span_s"] / r["pace"] for r in rows if r["chunks"] and r["pace"] > 0)
    print()
    print("| figure | simulated s | wall s |")
    print("|---|---|---|")
    print(f"| lost, minimum | {min(lost):.2f} | {min(wall):.2f} |")
    print(f"| lost, median | {statistics.median(lost):.2f} | {statistics.median(wall):.2f} |")
    print(f"| lost, maximum | {max(lost):.2f} | {max(wall):.2f} |")
    print(f"| reference: one chunk's span (median) | {span:.2f} | {wall_span:.2f} |")
    print(f"| maximum / chunk span | {max(lost) / span:.2f} | |")
    print(f"| run pace (simulated / wall s), median | {statistics.median(r['pace'] for r in rows):.2f} | |")


if __name__ == "__main__":
    main()
