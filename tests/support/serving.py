"""``eadc serve`` as a real child process on a free loopback port, for the
tests that need a socket: the stream, the viewer, signals, the browser,
network rigs.  tests/conftest.py's ``serve`` shares one per set of flags."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
FINAL = ("completed", "stopped", "aborted", "failed")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Api:
    """What the tests ask of a server through its API alone (``self.http``,
    an httpx or TestClient client): shared by the real process below and by
    the app in process (support.app)."""

    http: httpx.Client

    def wait_for(self, run_id: str, states=FINAL, timeout: float = 60.0, key: str = "state") -> dict:
        """The run's status once its ``key`` (state, or verdict) is one of ``states``."""
        deadline = time.monotonic() + timeout
        while True:
            s = self.http.get(f"/api/runs/{run_id}").json()
            if s[key] in states or time.monotonic() > deadline:
                return s
            time.sleep(0.05)

    def wait_for_campaign(self, campaign_id: str, timeout: float = 180.0) -> dict:
        """The campaign's status once it is no longer running (or at ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            c = self.http.get(f"/api/campaigns/{campaign_id}").json()
            if c["state"] != "running" or time.monotonic() > deadline:
                return c
            time.sleep(0.2)

    def runs(self) -> list[dict]:
        return self.http.get("/api/runs").json()

    def recordings_ids(self) -> list[str]:
        return [r["id"] for r in self.http.get("/api/recordings").json()]

    def wait_until_idle(self, timeout: float = 15.0) -> None:
        """Until no run is active (or ``timeout``): the next test may start one."""
        deadline = time.monotonic() + timeout
        while self.http.get("/api/health").json()["active_run"] and time.monotonic() < deadline:
            time.sleep(0.05)

    def settle(self, timeout: float = 60.0) -> None:
        """As a freshly started server: the active run (if any) stopped and
        ended, every latched trip acknowledged.  The recordings stay."""
        auth = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        active = self.http.get("/api/health").json()["active_run"]
        if active:
            self.http.post(f"/api/runs/{active}/stop", headers=auth)
            self.wait_for(active, timeout=timeout)
        self.wait_until_idle(timeout)
        self.http.post("/api/alarms/ack", headers=auth)


class Server(Api):
    """``python -m server.cli serve`` (``--no-viewer`` unless ``viewer``),
    its output in a log file beside the recordings folder; stopped with
    SIGTERM, as an operator's Ctrl-C."""

    def __init__(self, recordings: Path, *extra: str, viewer: bool = False, timeout: float = 60.0):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.recordings = recordings
        self.token = extra[extra.index("--token") + 1] if "--token" in extra else None
        self.log = (recordings.parent / f"serve-{self.port}.log").open("w+")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--recordings", str(recordings), *([] if viewer else ["--no-viewer"]),
             # campaigns beside the recordings, never in the checkout
             *([] if "--campaigns" in extra else ["--campaigns", str(recordings.parent / "campaigns")]), *extra],
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        # generous: on a loaded 2-core machine an answer can take more than 10 s (a wait, never an assertion).
        # No kept-alive connection: uvicorn closes one idle for 5 s, and a request sent on it as it
        # closes is reset (a test that waited on the browser between two requests failed so)
        self.http = httpx.Client(base_url=self.url, timeout=60.0, limits=httpx.Limits(max_keepalive_connections=0))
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
