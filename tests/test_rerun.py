"""Rerun: replay to .rrd (read back with rerun's own reader), the supervised
viewer (ports, bind address, process group) and a live run into its gRPC
server (the web viewer in Chromium: tests/test_offline.py)."""
from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import socket
import subprocess
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from engine.presets import build_config
from engine.recording import load
from engine.run import Run
from engine.telemetry import COL, FIELDS
from server.replay import replay
from server.replay_cli import add_replay_parser
from server.rerun_blueprint import APP_ID, recording_name
from server.rerun_live import LiveLogger
from server.tap import LiveTap
from server.viewer import Viewer, ViewerError
from support.blueprint import view_names

pytestmark = pytest.mark.slow   # the Rerun viewer: live logging, a stress of 720 loggers

ROOT = Path(__file__).resolve().parents[1]


# --- helpers -------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def eadc(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="eadc")
    add_replay_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


def rrd_series(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(t in s, values) of a Scalars entity, read with rerun's own RrdReader."""
    reader = RrdReader(path)
    [store] = reader.recordings()
    ts, vs = [], []
    for chunk in reader.stream(store=store):
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            ts.append(batch.column("t").cast(pa.int64()).to_numpy() * 1e-9)
            vs.append(batch.column("Scalars:scalars").flatten().to_numpy())
    assert ts, f"{entity} is not in {path}"
    t, v = np.concatenate(ts), np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def rrd_property(path: Path, column: str):
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/__properties":
            batch = chunk.to_record_batch()
            if column in batch.schema.names:
                return batch.column(column).to_pylist()[0][0]
    return None


def fingerprint(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return hashlib.sha256(path.read_bytes()).hexdigest(), st.st_mtime_ns, st.st_size


@pytest.fixture(scope="module")
def sim3_mcap(tmp_path_factory) -> Path:
    run = Run(build_config("sim3", sets=["duration=2"]), out_dir=tmp_path_factory.mktemp("recordings"))
    status = run.execute()
    assert status["state"] == "completed", status
    return run.path


# --- (a) replay into an .rrd -----------------------------------------------------

@pytest.mark.parametrize("rate, expected", [("500", 1000), ("125", 250), ("5000", 2000)])
def test_replay_saves_rrd_with_decimated_samples(sim3_mcap, tmp_path, rate, expected):
    """2 s of sim3 at dt = 1 ms: duration * rate samples, or every step when
    the rate exceeds the step rate; the values are the recorded ones."""
    before = fingerprint(sim3_mcap)
    out = tmp_path / "replay.rrd"
    assert eadc("replay", str(sim3_mcap), "--speed", "max", "--save", str(out), "--rate", rate) == 0
    assert fingerprint(sim3_mcap) == before, "the replay altered the recording"

    rec = load(sim3_mcap)
    stride = max(1, round(1.0 / (float(rate) * rec.config["dt"])))
    # in the dashboard's units: tau_hat in ms, displacements in mm
    for entity, field, scale in (("/tau/tau_hat", "tau_hat", 1e3), ("/displacement/y", "y", 1e3),
                                 ("/k/k_hat", "k_hat", 1.0)):
        t, v = rrd_series(out, entity)
        assert len(t) == expected, f"{entity}: {len(t)} samples, expected {expected}"
        np.testing.assert_allclose(t, rec.signals["t"][::stride], atol=1e-9)
        np.testing.assert_allclose(v, rec.signals[field][::stride] * scale, rtol=1e-12)

    [store] = RrdReader(out).recordings()
    assert store.application_id == APP_ID
    assert store.recording_id.startswith(f"{rec.run_id}-replay-")
    # a replay says so first: the viewer's recordings panel cuts names at their end
    assert rrd_property(out, "RecordingInfo:name").startswith("replay ")
    assert " sim3 " in rrd_property(out, "RecordingInfo:name")
    assert RrdReader(out).blueprints(), "the .rrd carries no blueprint"


def test_blueprint_titles_name_the_dashboards_units_and_hide_panels_without_data():
    from server.rerun_blueprint import blueprint

    names = view_names(blueprint(simulated=True, force=True))
    assert names[:4] == ["tau_hat (ms)", "k_hat (-)", "d, r, y (mm)", "tracking error y - d (mm)"]
    assert any(n.startswith("F-y") and "(kN)" in n and "(mm)" in n for n in names)
    assert not any(n.startswith("F-y") for n in view_names(blueprint(simulated=True, force=False)))
    for name in names:
        assert "(s)" not in name and "(m)" not in name, name   # no SI units beside the dashboard's


def test_a_rig_without_force_gets_no_f_y_diagram_and_one_with_force_does(sim3_mcap, tmp_path):
    """sim3 (first-order plant: F = 0) has no F-y entity; test-a (isolator
    on the servo-hydraulic rig) has one, in kN against mm."""
    out = tmp_path / "sim3.rrd"
    replay(sim3_mcap, speed="max", save=out)
    entities = {c.entity_path for c in RrdReader(out).stream() if not c.is_static}
    assert "/xy/r_y/points" in entities and "/xy/F_y/points" not in entities
    run = Run(build_config("test-a", sets=["duration=0.5"]), out_dir=tmp_path)
    assert run.execute()["state"] == "completed"
    out = tmp_path / "test-a.rrd"
    replay(run.path, speed="max", save=out)
    chunks = [c for c in RrdReader(out).stream() if c.entity_path == "/xy/F_y/points" and not c.is_static]
    assert chunks
    xy = np.concatenate([c.to_record_batch().column("Points2D:positions").flatten().flatten().to_numpy()
                         for c in chunks]).reshape(-1, 2)
    rec = load(run.path)
    every = max(1, round(1.0 / (500 * rec.config["dt"])))
    np.testing.assert_allclose(xy[:, 0], rec.signals["y"][::every] * 1e3, rtol=1e-6)     # mm
    np.testing.assert_allclose(xy[:, 1], rec.signals["F"][::every] * 1e-3, rtol=1e-6)    # kN


def test_a_replay_of_two_actuators_shows_each_and_the_dofs_and_no_true_values(tmp_path):
    """A maRTHS recording: actuator 2's d, r, y and estimates and the DOFs X
    and theta (asked for and imposed) are in the view, in mm and mrad, with
    the recorded values; its plant has no first-order truth, so no true
    series; a one-actuator view has none of its panels."""
    from server.rerun_blueprint import blueprint

    run = Run(build_config("marths", sets=["duration=0.5"]), out_dir=tmp_path)
    assert run.execute()["state"] == "completed"
    out = tmp_path / "marths.rrd"
    replay(run.path, speed="max", save=out)
    rec = load(run.path)
    every = max(1, round(1.0 / (500 * rec.config["dt"])))
    for entity, field, scale in (("/actuator2/y", "y_2", 1e3), ("/actuator2/r", "r_2", 1e3),
                                 ("/tau/tau_hat_2", "tau_hat_2", 1e3), ("/dofs/X/imposed", "X", 1e3),
                                 ("/dofs/theta/asked", "theta_target", 1e3), ("/displacement/y", "y", 1e3)):
        t, v = rrd_series(out, entity)
        np.testing.assert_allclose(t, rec.signals["t"][::every], atol=1e-9)
        np.testing.assert_allclose(v, rec.signals[field][::every] * scale, rtol=1e-12, equal_nan=True)
    entities = {c.entity_path for c in RrdReader(out).stream() if not c.is_static}
    assert "/tau/tau_true" not in entities and "/k/k_true" not in entities
    names = view_names(blueprint(simulated=True, actuators=2))
    assert {"actuator 1: d, r, y (mm)", "actuator 2: d, r, y (mm)", "X asked for and imposed (mm)",
            "theta asked for and imposed (mrad)"} <= set(names)
    assert not {n for n in view_names(blueprint(simulated=True)) if "actuator" in n or "theta" in n}


def test_a_replay_of_many_chunks_shows_every_step_the_live_view_showed(tmp_path):
    """Replay reads chunk by chunk and keeps steps 0, m, 2m, ... wherever a
    chunk starts: case1 for 5 s (50,000 steps in several chunks) at the
    live view's 500 Hz is every 20th step of the file, none twice."""
    run = Run(build_config("case1", sets=["duration=5"]), out_dir=tmp_path)
    assert run.execute()["state"] == "completed"
    out = tmp_path / "case1.rrd"
    replay(run.path, speed="max", save=out)
    rec = load(run.path)
    every = round(1.0 / (500 * rec.config["dt"]))
    assert every == 20
    values = rrd_series(out, "/tau/tau_hat")[1]
    np.testing.assert_allclose(values, rec.signals["tau_hat"][::every] * 1e3, rtol=1e-6)      # ms


def test_replay_is_a_new_recording_each_time_and_keeps_real_time(sim3_mcap, tmp_path):
    before = fingerprint(sim3_mcap)
    t0 = time.monotonic()
    first = replay(sim3_mcap, speed=1, save=tmp_path / "a.rrd")
    real_time = time.monotonic() - t0
    t0 = time.monotonic()
    second = replay(sim3_mcap, speed=10, save=tmp_path / "b.rrd")
    ten_x = time.monotonic() - t0
    assert first != second
    assert 1.8 <= real_time < 10.0, f"speed 1 replayed 2 s of run in {real_time:.2f} s"
    assert 0.15 <= ten_x < 2.0, f"speed 10 replayed 2 s of run in {ten_x:.2f} s"
    assert len(rrd_series(tmp_path / "b.rrd", "/tau/tau_hat")[0]) == 1000
    assert fingerprint(sim3_mcap) == before


def test_replay_errors_are_sentences(sim3_mcap, tmp_path, capsys):
    assert eadc("replay", str(tmp_path / "missing.mcap"), "--save", str(tmp_path / "x.rrd")) == 1
    assert "no such file" in capsys.readouterr().err
    port = free_port()           # nothing listens there
    assert eadc("replay", str(sim3_mcap), "--connect", f"rerun+http://127.0.0.1:{port}/proxy") == 1
    err = capsys.readouterr().err
    assert f"no Rerun viewer answers at rerun+http://127.0.0.1:{port}/proxy" in err
    with pytest.raises(SystemExit):
        eadc("replay", str(sim3_mcap), "--speed", "fast")
    assert "use 1 (real time), 10 (10x faster) or max" in capsys.readouterr().err


def test_live_logger_to_rrd_keeps_one_recording_per_run(tmp_path):
    run = Run(build_config("sim3", sets=["duration=2"]), out_dir=None)
    out = tmp_path / "live.rrd"
    tap = LiveTap(run.config.dt, 500)
    logger = LiveLogger(tap, run.id, recording_name("sim3", "2026-12-14T10:00:00+00:00"), save_path=out)
    calls: list[float] = []

    def timed(rows):
        t = time.perf_counter()
        tap.listener(rows)
        calls.append(time.perf_counter() - t)
    run.subscribe(timed)
    assert run.execute()["state"] == "completed"
    tap.finish()
    logger.join(30)
    assert logger.done and logger.error is None and logger.sent == 1000
    assert max(calls) < 0.05, f"listener took {max(calls) * 1e3:.1f} ms"
    [store] = RrdReader(out).recordings()
    assert store.recording_id == run.id
    assert rrd_property(out, "RecordingInfo:name") == "live sim3 2026-12-14 10:00:00 UTC"
    rec_t = np.arange(1000) * 2e-3
    for entity in ("/tau/tau_hat", "/tau/tau_true", "/k/k_hat", "/displacement/y", "/error/y_minus_d"):
        t, _ = rrd_series(out, entity)
        np.testing.assert_allclose(t, rec_t, atol=1e-9, err_msg=entity)     # the tap's windows, each once


def test_a_live_run_of_two_actuators_logs_each_and_the_dofs(tmp_path):
    """The live view of a maRTHS run: its tap keeps actuator 2's and the
    DOFs' columns, and the logger sends them with the run's values."""
    run = Run(build_config("marths", sets=["duration=0.5"]), out_dir=tmp_path)
    out = tmp_path / "live.rrd"
    tap = LiveTap(run.config.dt, 500, actuators=2)
    logger = LiveLogger(tap, run.id, recording_name("marths", None), save_path=out, actuators=2)
    run.subscribe(tap.listener)
    assert run.execute()["state"] == "completed"
    tap.finish()
    logger.join(30)
    assert logger.done and logger.error is None
    rec = load(run.path)
    for entity, field, scale in (("/actuator2/y", "y_2", 1e3), ("/dofs/theta/imposed", "theta", 1e3),
                                 ("/k/k_hat_2", "k_hat_2", 1.0)):
        t, v = rrd_series(out, entity)
        k = np.rint(t / run.config.dt).astype(int)
        assert len(k) > 100, entity
        np.testing.assert_allclose(v, rec.signals[field][k] * scale, rtol=1e-12, err_msg=entity)
    entities = {c.entity_path for c in RrdReader(out).stream() if not c.is_static}
    assert "/tau/tau_true" not in entities


def test_a_real_rig_gets_no_true_values(tmp_path):
    out = tmp_path / "real.rrd"
    rows = np.zeros((100, len(FIELDS)))
    rows[:, COL["t"]] = np.arange(100) * 1e-3
    rows[:, COL["tau_true"]] = rows[:, COL["k_true"]] = np.nan
    tap = LiveTap(1e-3, 500)
    with LiveLogger(tap, "real-rig-run", "test-a 2026-12-14 10:00:00 UTC", simulated=False, save_path=out):
        tap.listener(rows[:60])
        tap.listener(rows[60:])
        tap.finish()
    entities = {c.entity_path for c in RrdReader(out).stream() if not c.is_static}
    assert "/tau/tau_hat" in entities and "/k/k_hat" in entities
    assert "/tau/tau_true" not in entities and "/k/k_true" not in entities
    assert len(rrd_series(out, "/tau/tau_hat")[0]) == 50      # 100 steps of 1 ms at 500 Hz


def _rerun_threads() -> int:
    """Threads of this process that belong to Rerun recording streams."""
    names = []
    for t in os.listdir("/proc/self/task"):
        try:
            names.append(Path(f"/proc/self/task/{t}/comm").read_text().strip())
        except (FileNotFoundError, ProcessLookupError):   # a thread that ended meanwhile (ENOENT or ESRCH)
            pass
    return sum(n.startswith(("RecordingStream", "ChunkBatcher")) for n in names)


def test_finished_live_loggers_free_their_rerun_streams_and_threads():
    """rerun-sdk 0.41 keeps a dropped stream's two threads until its orphans
    are cleaned up, and never frees a stream that sent a blueprint through
    ``send_blueprint``: 20 runs into a live viewer leave no thread behind."""
    viewer = Viewer("127.0.0.1", free_port(), free_port()).start()
    try:
        before = _rerun_threads()
        rows = np.zeros((2000, len(FIELDS)))
        rows[:, COL["t"]] = np.arange(2000) * 1e-3
        for i in range(20):
            tap = LiveTap(1e-3, 500)
            logger = LiveLogger(tap, f"run-{i}", f"run {i}", viewer.grpc_url, batch_s=0.01)
            tap.listener(rows)
            tap.finish()
            logger.join(30)
            assert logger.done and logger.error is None and logger.sent == 1000
        deadline = time.monotonic() + 5
        while _rerun_threads() > before and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _rerun_threads() == before, f"{_rerun_threads() - before} Rerun threads left after 20 runs"
    finally:
        viewer.stop()


_CHURN = """
import sys, threading
import numpy as np
from engine.telemetry import COL, FIELDS
from server.rerun_live import LiveLogger
from server.tap import LiveTap

url = sys.argv[1]
rows = np.random.default_rng(1).normal(size=(1000, len(FIELDS)))
rows[:, COL["t"]] = np.arange(1000) * 1e-3

def churn(k):
    for i in range(120):
        tap = LiveTap(1e-3, 500)
        logger = LiveLogger(tap, f"churn-{k}-{i}", "churn", url, batch_s=0.005)
        tap.listener(rows)
        tap.finish()
        logger.join()
        assert logger.error is None and logger.sent == 500, (logger.error, logger.sent)

threads = [threading.Thread(target=churn, args=(k,)) for k in range(6)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print("ok")
"""


def test_loggers_opening_and_freeing_streams_at_once_do_not_deadlock():
    """rerun-sdk 0.41 deadlocks a process that creates a stream while
    another is freed (server.rerun_stream._SDK says why); 6 threads x 120
    loggers churn against a live viewer, in a child process so that a
    deadlock (which holds the GIL) fails this test instead of hanging it."""
    import sys

    viewer = Viewer("127.0.0.1", free_port(), free_port()).start()
    try:
        try:
            p = subprocess.run([sys.executable, "-c", _CHURN, viewer.grpc_url], cwd=ROOT, capture_output=True,
                               text=True, timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail("720 loggers on 6 threads did not finish in 120 s: deadlocked in rerun-sdk")
        assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]
    finally:
        viewer.stop()


# --- (b) the supervised viewer ---------------------------------------------------

def listening(pids: list[int]) -> list[str]:
    """Local addresses of the TCP and UDP sockets these pids listen on."""
    out = subprocess.run(["ss", "-ltunpH"], capture_output=True, text=True, check=True).stdout
    found = []
    for line in out.splitlines():
        if any(f"pid={pid}," in line for pid in pids):
            found.append(line.split()[4])
    return found


def test_viewer_binds_its_host_only_and_leaves_nothing_behind():
    grpc, web = free_port(), free_port()
    viewer = Viewer("127.0.0.1", grpc, web).start()
    try:
        pids = viewer.pids()
        assert pids, "no viewer process"
        addresses = listening(pids)
        assert sorted(addresses) == sorted([f"127.0.0.1:{grpc}", f"127.0.0.1:{web}"]), addresses
        assert viewer.grpc_url == f"rerun+http://127.0.0.1:{grpc}/proxy"
        assert viewer.web_url == (f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}"
                                  "%2Fproxy&notebook=1")

        with pytest.raises(ViewerError, match=f"port {grpc} on 127.0.0.1 is taken") as err:
            Viewer("127.0.0.1", grpc, free_port()).start()
        assert err.value.port == grpc and err.value.role == "grpc"
        assert "choose another port" in str(err.value)
        with pytest.raises(ViewerError, match=f"port {web} on 127.0.0.1 is taken"):
            Viewer("127.0.0.1", free_port(), web).start()
        assert viewer.running, "a refused second viewer disturbed the first"
    finally:
        viewer.stop()
    assert viewer.pids() == [] and not any(_alive(p) for p in pids), pids
    assert listening(pids) == []
    Viewer("127.0.0.1", grpc, web).start().stop()    # the ports are free again


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_viewer_through_the_wrapper_script_ends_its_whole_group():
    """The ``rerun`` script starts the binary as a second process; stop()
    ends both."""
    wrapper = shutil.which("rerun")
    if wrapper is None:
        pytest.skip("no rerun script on PATH")
    viewer = Viewer("127.0.0.1", free_port(), free_port(), executable=wrapper).start()
    try:
        deadline = time.monotonic() + 5
        while len(viewer.pids()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        pids = viewer.pids()
        assert len(pids) >= 2, f"expected the wrapper and the binary, found {pids}"
    finally:
        viewer.stop()
    assert not any(_alive(p) for p in pids), pids


# --- (c) live into the viewer's gRPC server ---------------------------------------
# (the web viewer drawing a live run's tau_hat in Chromium, through the server:
# tests/test_offline.py, the suite's one viewer page)

def test_a_realtime_run_streams_every_step_into_the_supervised_viewer():
    import httpx

    viewer = Viewer("127.0.0.1", free_port(), free_port()).start()
    try:
        page = httpx.get(viewer.web_url, timeout=30)           # its own web server serves the viewer's page
        assert page.status_code == 200 and "<title>Rerun Viewer</title>" in page.text, page.text[:300]
        run = Run(build_config("sim3", sets=["duration=3", "mode=realtime", "max_consecutive_overruns=0",
                                             "max_overrun_fraction=1"]), out_dir=None)
        now = datetime.now(timezone.utc).isoformat()
        tap = LiveTap(run.config.dt, 500)
        run.subscribe(tap.listener)
        logger = LiveLogger(tap, run.id, recording_name("sim3", now), viewer.grpc_url)
        worker = threading.Thread(target=run.execute, daemon=True)
        worker.start()
        worker.join(120)       # generous: the kernels load first on a loaded machine (a wait, not a test)
        tap.finish()
        logger.join(60)
        assert run.state == "completed" and logger.sent == 1500 and logger.error is None
    finally:
        viewer.stop()
