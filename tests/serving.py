"""``eadc serve`` as a real child process on a free loopback port, for the
API, dashboard and viewer tests."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
FINAL = ("completed", "stopped", "aborted", "failed")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m server.cli serve`` (``--no-viewer`` unless ``viewer``),
    its output in a log file beside the recordings folder; stopped with
    SIGTERM, as an operator's Ctrl-C."""

    def __init__(self, recordings: Path, *extra: str, viewer: bool = False, timeout: float = 60.0):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.recordings = recordings
        self.log = (recordings.parent / f"serve-{self.port}.log").open("w+")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--recordings", str(recordings), *([] if viewer else ["--no-viewer"]),
             # campaigns beside the recordings, never in the checkout
             *([] if "--campaigns" in extra else ["--campaigns", str(recordings.parent / "campaigns")]), *extra],
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.http = httpx.Client(base_url=self.url, timeout=10.0)
        deadline = time.monotonic() + timeout  # a cold numba cache compiles the loop first
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"eadc serve exited with {self.proc.returncode}:\n{self.output()}")
            try:
                if self.http.get("/api/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                self.close()
                raise RuntimeError(f"eadc serve did not answer within {timeout:g} s:\n{self.output()}")
            time.sleep(0.1)

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def close(self) -> str:
        """Stop the server; returns everything it printed."""
        self.http.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        out = self.output()
        self.log.close()
        return out

    def wait_for(self, run_id: str, states=FINAL, timeout: float = 60.0, key: str = "state") -> dict:
        """The run's status once its ``key`` (state, or verdict) is one of ``states``."""
        deadline = time.monotonic() + timeout
        while True:
            s = self.http.get(f"/api/runs/{run_id}").json()
            if s[key] in states or time.monotonic() > deadline:
                return s
            time.sleep(0.05)
