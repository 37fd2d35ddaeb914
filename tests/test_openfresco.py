"""The network rig (rig.kind = openfresco-tcp) against `eadc rig-emulator` run as
a real process on a free loopback port: OpenFresco's generic TCP protocol end
to end, the same tracking as the in-process rig, and every injected fault
ending the run aborted with its reason, on time, with a readable recording;
peers that are not OpenFresco servers get a clear error and nothing hangs."""
import http.server
import os
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from engine.presets import build_config
from engine.recording import load
from engine.rigs.openfresco import OpenFrescoError
from engine.run import Run

from support.emulators import ROOT, started
from support.safety import SHORT_SAFE_STATE, assert_hold_then_ramp

pytestmark = pytest.mark.slow   # the network rig: emulator processes, realtime sessions

# every emulator a test here needs, started at once (each is a process)
EMULATORS = {
    "sim3": ["--preset", "sim3"],
    "test-c": ["--preset", "test-c"],
    "drop": ["--preset", "sim3", "--drop-after", "300"],
    "stall": ["--preset", "sim3", "--stall-after", "300"],
    "nan": ["--preset", "sim3", "--nan-after", "300"],
    "out-of-range": ["--preset", "sim3", "--out-of-range-after", "300"],
    "latency": ["--preset", "sim3", "--set", "dt=0.002", "--latency-ms", "3"],
    "jitter": ["--preset", "sim3", "--jitter-ms", "1000", "--seed", "3"],
    "handshake-close": ["--preset", "sim3", "--bad-handshake", "close"],
    "handshake-echo": ["--preset", "sim3", "--bad-handshake", "echo"],
}


@pytest.fixture(scope="module")
def emulators(tmp_path_factory):
    with started(EMULATORS, tmp_path_factory.mktemp("emulators")) as running:
        yield running


def network(preset: str, port: int, *sets: str):
    return build_config(preset, sets=["rig.kind=openfresco-tcp", f"rig.port={port}", *sets])


# ---- the protocol end to end ---------------------------------------------------

@pytest.mark.parametrize("preset", ["sim3", "test-c"])
def test_tracking_over_the_network_matches_the_in_process_rig(emulators, tmp_path, preset):
    emu = emulators[preset]
    local = Run(build_config(preset), out_dir=None).execute()
    remote = Run(network(preset, emu.port), out_dir=tmp_path, run_id="net").execute()
    assert remote["state"] == "completed", remote["reason"]
    assert abs(remote["metrics"]["nrms_pct"] - local["metrics"]["nrms_pct"]) < 0.5
    rec = load(tmp_path / "net.mcap")
    assert rec.timing and np.all(rec.signals["rtt"] > 0) and np.all(np.isnan(rec.signals["tau_true"]))
    assert f"127.0.0.1:{emu.port}" in rec.info["rig"]
    assert remote["metrics"]["rtt_p50_us"] > 0
    # the controller side received exactly the recorded commands, then the terminate code
    session = emu.session_end()
    np.testing.assert_array_equal(emu.commands(session), rec.signals["r"])
    assert any(re.search(rf"session {session} .*terminate \(99\) after {rec.n_steps} commands", x) for x in emu.lines)


def test_stop_request_reaches_the_rig_as_hold_then_ramp(emulators, tmp_path):
    emu = emulators["sim3"]
    run = Run(network("sim3", emu.port, *SHORT_SAFE_STATE), out_dir=tmp_path, run_id="stop")
    run.subscribe(lambda rows: run.stop("operator pressed stop") if rows[-1, 0] >= 1.0 else None)
    status = run.execute()
    assert status["state"] == "stopped" and status["reason"] == "operator pressed stop"
    rec = load(tmp_path / "stop.mcap")
    session = emu.session_end()
    commands = emu.commands(session)
    np.testing.assert_array_equal(commands, rec.signals["r"])
    k0 = round(next(e for e in rec.events if e["kind"] == "safe-state")["t"] / rec.config["dt"])
    assert commands[k0] == commands[k0 - 1], "the rig gets the hold command at the next step"
    assert_hold_then_ramp(commands, k0, len(commands) - 1, run.config)


# ---- every injected fault ends the run aborted, on time, recorded ------------

def _aborted(emu, tmp_path, *sets, mode="fast"):
    cfg = network("sim3", emu.port, f"mode={mode}", *SHORT_SAFE_STATE, *sets)
    t0 = time.monotonic()
    status = Run(cfg, out_dir=tmp_path, run_id="fault").execute()
    elapsed = time.monotonic() - t0
    assert status["state"] == "aborted", status["reason"]
    rec = load(tmp_path / "fault.mcap")
    assert rec.complete and rec.state == "aborted" and rec.reason == status["reason"]
    assert rec.events[-1]["kind"] == "abort"
    session = emu.session_end()
    return cfg, status, rec, emu.commands(session), elapsed


@pytest.mark.parametrize("fault,what", [("drop", "closed the connection after 300 steps"),
                                        ("stall", "within rig.step_timeout = 0.3 s after 300 steps")])
def test_lost_rig_aborts_at_once_with_every_step_before_it(emulators, tmp_path, fault, what):
    emu = emulators[fault]
    cfg, status, rec, commands, elapsed = _aborted(emu, tmp_path, "rig.step_timeout=0.3")
    assert status["reason"].startswith("network rig: ") and what in status["reason"]
    assert f"127.0.0.1:{emu.port}" in status["reason"]
    assert rec.n_steps == 300 and np.all(np.isfinite(rec.signals["y"]))
    np.testing.assert_array_equal(commands, rec.signals["r"])  # no safe state: the rig is gone
    event = next(e for e in rec.events if e["kind"] == "network")
    assert event["values"]["host"] == "127.0.0.1" and event["values"]["port"] == emu.port
    assert event["values"]["step"] == 300
    assert elapsed < 0.3 + 10  # the step timeout, and a generous allowance for a busy machine
    if fault == "stall":
        assert status["metrics"]["wall_s"] >= 0.3


def test_jittery_reply_beyond_the_step_timeout_aborts(emulators, tmp_path):
    emu = emulators["jitter"]
    cfg, status, rec, commands, elapsed = _aborted(emu, tmp_path, "rig.step_timeout=0.2")
    assert "no reply from the OpenFresco server" in status["reason"] and "rig.step_timeout = 0.2 s" in status["reason"]
    np.testing.assert_array_equal(commands, rec.signals["r"])
    assert elapsed < 1.0 * (rec.n_steps + 2) + 10


@pytest.mark.parametrize("fault,reason", [("nan", "interlock: non-finite reading from the rig: y = nan"),
                                          ("out-of-range", "interlock: |y| = 10 m exceeds rig.safety.max_y")])
def test_bad_reading_takes_the_rig_to_its_safe_state(emulators, tmp_path, fault, reason):
    emu = emulators[fault]
    cfg, status, rec, commands, elapsed = _aborted(emu, tmp_path)
    assert status["reason"].startswith(reason)
    # the rig still answers: it received the hold and the ramp, as recorded
    np.testing.assert_array_equal(commands, rec.signals["r"])
    assert_hold_then_ramp(commands, 300, len(commands) - 1, cfg)


@pytest.mark.alone
def test_latency_beyond_the_period_aborts_realtime_through_the_safe_state(emulators, tmp_path):
    emu = emulators["latency"]
    cfg, status, rec, commands, elapsed = _aborted(emu, tmp_path, "dt=0.002", "max_consecutive_overruns=5",
                                                   mode="realtime")
    assert status["reason"] == "5 consecutive realtime overruns (max_consecutive_overruns)"
    assert status["metrics"]["overruns"] >= 5 and np.all(rec.signals["rtt"] >= 0.003)
    np.testing.assert_array_equal(commands, rec.signals["r"])
    assert_hold_then_ramp(commands, 5, len(commands) - 1, cfg)


# ---- peers that are not what they should be ---------------------------------

def _refused(port, timeout=1.0):
    cfg = build_config("sim3", sets=["rig.kind=openfresco-tcp", f"rig.port={port}", f"rig.connect_timeout={timeout}"])
    run = Run(cfg, out_dir=None)
    t0 = time.monotonic()
    with pytest.raises(OpenFrescoError) as info:
        run.execute()
    assert time.monotonic() - t0 < timeout + 5
    assert run.state == "created"
    message = str(info.value)
    assert f"127.0.0.1:{port}" in message
    return message


@pytest.mark.parametrize("fault,what", [
    ("handshake-close", r"closed the connection after the handshake \[1, 0, 0, 0, 0, 1, 0, 0, 1, 0, 256\]"),
    ("handshake-echo", r"not an OpenFresco generic TCP server: after the handshake .* it sent bytes 01 00 00 00"),
])
def test_wrong_handshake_is_a_clear_error(emulators, tmp_path, fault, what):
    message = _refused(emulators[fault].port)
    assert re.search(what, message), message


class _Peer:
    """A TCP server in a thread that answers every connection with ``handle(conn)``."""

    def __init__(self, handle):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.handle = handle
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(5)
            try:
                self.handle(conn)
            except OSError:
                pass

    def close(self):
        self.sock.close()


def _garbage(conn):
    conn.sendall(bytes(range(200, 256)) * 2)
    conn.recv(4096)


def _http_400(conn):
    conn.recv(4096)
    conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")


@pytest.mark.parametrize("handle,what", [
    (_garbage, r"not an OpenFresco generic TCP server: .* it sent bytes c8 c9 ca"),
    (_http_400, r"it sent text 'HTTP/1.1 400 Bad Request.*, an HTTP server"),
])
def test_peer_that_is_not_an_openfresco_server_is_named(handle, what):
    peer = _Peer(handle)
    try:
        assert re.search(what, _refused(peer.port))
    finally:
        peer.close()


def test_http_server_that_waits_for_a_request_line_does_not_hang_the_client():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        message = _refused(server.server_address[1], timeout=1.0)
        assert "sent no reply to getDaqResponse within 1 s" in message
    finally:
        server.shutdown()
        server.server_close()


def test_cli_without_a_server_suggests_the_emulator():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-m", "engine.cli", "run", "--preset", "sim3", "--no-record", "--quiet",
                           "--set", "rig.kind=openfresco-tcp", "--set", f"rig.port={port}"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"127.0.0.1:{port}: connection refused" in done.stderr
    assert f"eadc rig-emulator --port {port}" in done.stderr


# ---- polled and blocking receives --------------------------------------------

def test_a_blocking_receive_tracks_and_times_out_like_a_polled_one(emulators, tmp_path):
    """rig.poll = false: the client sleeps in poll(2) for each reply; the same
    commands reach the rig, and a stalled rig still ends the run on time."""
    emu = emulators["sim3"]
    status = Run(network("sim3", emu.port, "rig.poll=false", "duration=2"), out_dir=tmp_path, run_id="blk").execute()
    assert status["state"] == "completed"
    rec = load(tmp_path / "blk.mcap")
    assert "blocking receive" in rec.info["rig"]
    np.testing.assert_array_equal(emu.commands(emu.session_end()), rec.signals["r"])
    cfg, status, rec, commands, elapsed = _aborted(emulators["stall"], tmp_path, "rig.poll=false",
                                                   "rig.step_timeout=0.3")
    assert "within rig.step_timeout = 0.3 s after 300 steps" in status["reason"]
    assert elapsed < 0.3 + 10


def test_a_polled_emulator_serves_the_same_session(tmp_path):
    with started({"poll": ["--preset", "sim3", "--receive", "poll"]}, tmp_path) as emulators:
        emu = emulators["poll"]
        local = Run(build_config("sim3", sets=["duration=2"]), out_dir=None).execute()
        remote = Run(network("sim3", emu.port, "duration=2"), out_dir=tmp_path, run_id="p").execute()
        assert remote["state"] == "completed"
        assert abs(remote["metrics"]["nrms_pct"] - local["metrics"]["nrms_pct"]) < 0.5
        np.testing.assert_array_equal(emu.commands(emu.session_end()), load(tmp_path / "p.mcap").signals["r"])
