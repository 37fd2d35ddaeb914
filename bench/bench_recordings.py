"""The recordings index with 10,000 recordings.  A benchmark, not a test.

    python bench/bench_recordings.py [--n 10000] [--pages 300] [--duration 20] [--export FILE.mcap] [--smoke]

Makes ``--n`` real recordings (``engine.recording.RecordingWriter``, 20 steps
each; nine presets x three compensators x five states, one a minute apart,
NRMS varied) in a temporary folder, then measures with a real ``eadc serve``
(``--no-viewer``) on it, in this order:

  rebuild          the first start: no index, every file read (the console's progress lines kept);
  restart          a second start with the index intact, against a start on an empty folder
                   (the floor: Python, the app and the viewer-less services);
  page of 50       ``GET /api/recordings?limit=50&sort=...&<filter>`` over HTTP, sorts and filters
                   cycled, ``--pages`` requests, against ``GET /api/health`` in the same run;
  the live loop    a realtime sim3 run of ``--duration`` s twice: nobody polling, then the
                   Recordings tab's poll (a page of 50, newest first) once a second; its
                   overrun fraction and lateness p99 (the run's own metrics).

With ``--export FILE.mcap``: the size and time of each ``eadc export`` format
of that recording (the README quotes a 10-minute 10 kHz sim3 run:
``eadc run --preset sim3 --set duration=600 --set dt=0.0001``).

Goals (issue 20): page p99 <= 50 ms, restart ready <= 1 s (over the floor),
overruns unchanged by the poll.
"""
from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from engine.presets import PRESETS, build_config  # noqa: E402
from engine.recording import RecordingWriter  # noqa: E402
from engine.telemetry import COL, N_FIELDS  # noqa: E402

T0_NS = 1_767_225_600 * 10**9
STATES = ("completed", "completed", "stopped", "aborted", "failed")
COMPENSATORS = ("eadc", "none", "model-based")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def make_folder(folder: Path, n: int) -> float:
    """``n`` recordings; returns the seconds taken."""
    t0 = time.perf_counter()
    configs = {}
    for p in PRESETS:
        for c in COMPENSATORS:
            try:
                configs[p, c] = build_config(p, {"compensator": {"kind": c}}).model_dump(mode="json")
            except Exception:     # a compensator a preset cannot take
                continue
    keys = list(configs)
    rows = np.zeros((20, N_FIELDS))
    rows[:, COL["t"]] = np.arange(20) * 1e-3
    for i in range(n):
        preset, comp = keys[i % len(keys)]
        cfg = configs[preset, comp]
        w = RecordingWriter(folder / f"rec-{i:05d}.mcap", run_id=f"rec-{i:05d}", config=cfg,
                            info={"preset": preset, "rig": cfg["rig"]["kind"]}, substructure=False, timing=False,
                            start_ns=T0_NS + i * 60 * 10**9)
        w.write_block(rows)
        w.write_event(0.0, "start", "bench", {}, "info")
        state = STATES[i % len(STATES)]
        w.close(state, None if state == "completed" else "bench", {"nrms_pct": (i * 7919) % 1000 / 100,
                                                                   "delay_ms": (i * 104729) % 500 / 100})
    return time.perf_counter() - t0


class Serve:
    def __init__(self, folder: Path, log: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log.open("w+")
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--no-viewer", "--port", str(self.port), "--recordings",
             str(folder), "--campaigns", str(folder.parent / "campaigns"), "--log-level", "info"],
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1",
                                                                      "PYTHONPATH": str(REPO)})
        self.http = httpx.Client(base_url=self.url, timeout=30)
        while True:
            try:
                if self.http.get("/api/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError(self.output())
            time.sleep(0.01)
        self.ready_s = time.perf_counter() - self.t0

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def close(self) -> None:
        self.http.close()
        self.proc.terminate()
        self.proc.wait(timeout=30)
        self.log.close()


QUERIES = [{"sort": "-start"}, {"sort": "nrms_pct", "preset": "sim3"}, {"sort": "-delay_ms", "state": "stopped"},
           {"sort": "start", "compensator": "none", "rig": "first-order"}, {"sort": "-duration", "q": "rec-01"},
           {"sort": "preset", "since": "2026-01-02", "until": "2026-01-05"}]


def pages(srv: Serve, n: int) -> tuple[list[float], list[float], int]:
    """Latencies (ms) of ``n`` pages of 50 and of ``n`` health requests, interleaved."""
    page_ms, health_ms, totals = [], [], 0
    for i in range(n):
        t = time.perf_counter()
        r = srv.http.get("/api/recordings", params={"limit": 50, **QUERIES[i % len(QUERIES)]})
        page_ms.append((time.perf_counter() - t) * 1e3)
        assert r.status_code == 200, r.text
        totals += r.json()["total"]
        t = time.perf_counter()
        srv.http.get("/api/health")
        health_ms.append((time.perf_counter() - t) * 1e3)
    return page_ms, health_ms, totals


def live_run(srv: Serve, duration: float, poll: bool) -> dict:
    r = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {
        "mode": "realtime", "duration": duration, "max_consecutive_overruns": 0, "max_overrun_fraction": 1}},
        timeout=300)    # a new server's first realtime run loads the compiled loop first
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    stop = threading.Event()
    polled = []

    def poller():
        with httpx.Client(base_url=srv.url, timeout=30) as http:
            while not stop.wait(1.0):
                t = time.perf_counter()
                http.get("/api/recordings", params={"limit": 50, "sort": "-start"})
                polled.append((time.perf_counter() - t) * 1e3)
    thread = threading.Thread(target=poller, daemon=True)
    if poll:
        thread.start()
    while srv.http.get(f"/api/runs/{run_id}").json()["state"] in ("created", "running"):
        time.sleep(0.2)
    stop.set()
    if poll:
        thread.join()
    m = srv.http.get(f"/api/runs/{run_id}").json()["metrics"]
    return {"overrun_pct": m.get("overrun_pct"), "late_p99_us": m.get("lateness_p99_us"), "polls": len(polled),
            "poll_p99_ms": pct(polled, 99)}


def export_table(rec: Path, out_dir: Path) -> list[tuple]:
    rows = []
    for fmt in ("parquet", "csv", "mat", "h5"):
        out = out_dir / f"export.{fmt}"
        t = time.perf_counter()
        # what `eadc export` is, with the process's peak memory printed at its end
        code = ("import resource, sys; from server.cli import main; rc = main(sys.argv[1:]); "
                "print('peak_rss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); "
                "sys.exit(rc)")
        p = subprocess.run([sys.executable, "-c", code, "export", str(rec), "--format", fmt, "--out", str(out)],
                           cwd=REPO, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
        took = time.perf_counter() - t
        assert p.returncode == 0, p.stderr
        rss = int(p.stderr.split("peak_rss_kb")[1].split()[0]) / 1e3
        size = out.stat().st_size + (Path(f"{out}.json").stat().st_size if fmt == "csv" else 0)
        rows.append((fmt, size, took, rss))
        out.unlink()
        Path(f"{out}.json").unlink(missing_ok=True)
    return rows


def print_exports(rec: Path, root: Path) -> None:
    mb = rec.stat().st_size / 1e6
    print(f"\nexport of {rec.name} ({mb:,.0f} MB MCAP)")
    print(f"{'format':<8} {'size MB':>9} {'time s':>8} {'MB/s of MCAP':>13} {'peak RSS MB':>12}")
    try:
        for fmt, size, took, rss in export_table(rec, root):
            print(f"{fmt:<8} {size / 1e6:>9.1f} {took:>8.1f} {mb / took:>13.1f} {rss:>12.0f}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--pages", type=int, default=300)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--export", type=Path, help="a recording to time the exports of")
    ap.add_argument("--smoke", action="store_true", help="200 recordings, 30 pages, 2 s runs")
    ap.add_argument("--only-export", action="store_true", help="only the --export table")
    args = ap.parse_args()
    if args.only_export:
        if not args.export:
            ap.error("--only-export needs --export FILE.mcap")
        print_exports(args.export, Path(tempfile.mkdtemp(prefix="bench-export-", dir=args.export.parent)))
        return 0
    if args.smoke:
        args.n, args.pages, args.duration = 200, 30, 2.0
    root = Path(tempfile.mkdtemp(prefix="bench-recordings-"))
    try:
        folder = root / "recordings"
        folder.mkdir()
        made_s = make_folder(folder, args.n)
        size_mb = sum(p.stat().st_size for p in folder.iterdir()) / 1e6
        print(f"made {args.n:,} recordings ({size_mb:,.0f} MB) in {made_s:.1f} s")

        srv = Serve(folder, root / "rebuild.log")
        rebuild_s = srv.ready_s
        progress = [line for line in srv.output().splitlines() if "indexing" in line or "indexed" in line]
        srv.close()
        srv = Serve(folder, root / "restart.log")
        restart_s = srv.ready_s
        assert "files to read" not in srv.output(), srv.output()
        empty = root / "empty"
        empty.mkdir()
        floor = Serve(empty, root / "empty.log")
        floor_s = floor.ready_s
        floor.close()

        try:
            page_ms, health_ms, _ = pages(srv, args.pages)
            print("\nconsole during the rebuild:")
            for line in progress:
                print(f"  {line}")
            print(f"\n{'measure':<46} {'value':>12}")
            print(f"{'rebuild from the files: ready after':<46} {rebuild_s:>10.2f} s")
            print(f"{'restart, index intact: ready after':<46} {restart_s:>10.2f} s")
            print(f"{'start on an empty folder (floor): ready after':<46} {floor_s:>10.2f} s")
            print(f"{'restart over the floor':<46} {restart_s - floor_s:>+10.2f} s   (goal <= 1 s)")
            print(f"{'page of 50, sorted + filtered: p50':<46} {pct(page_ms, 50):>9.1f} ms")
            print(f"{'page of 50, sorted + filtered: p99':<46} {pct(page_ms, 99):>9.1f} ms   (goal <= 50 ms)")
            print(f"{'GET /api/health (reference): p50 / p99':<46} {pct(health_ms, 50):>5.1f} / "
                  f"{pct(health_ms, 99):.1f} ms", flush=True)
            live_run(srv, 0.5, poll=False)       # a first realtime run loads the compiled loop
            quiet = live_run(srv, args.duration, poll=False)
            polled = live_run(srv, args.duration, poll=True)
        finally:
            srv.close()
        print(f"\n{'realtime sim3 ' + format(args.duration, 'g') + ' s':<30} {'overruns %':>10} {'late p99 us':>11} "
              f"{'polls':>6} {'poll p99 ms':>11}")
        for name, m in (("nobody polling", quiet), ("tab polling at 1 Hz", polled)):
            print(f"{name:<30} {m['overrun_pct']:>10.3f} {m['late_p99_us']:>11.1f} {m['polls']:>6} "
                  f"{m['poll_p99_ms']:>11.1f}")
        if args.export:
            print_exports(args.export, root)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
