"""A client generated from the server's own /openapi.json by
openapi-python-client, whole (no operation or model dropped), drives a run,
a replay into the Rerun viewer and a download against a real
``python -m server.cli serve`` with a token."""
from __future__ import annotations

import importlib
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.slow   # a generated client package, a viewer server


TOKEN = "client-token"
# the generator knows application/octet-stream as a file; a PNG is one too
CONFIG = "content_type_overrides:\n  image/png: application/octet-stream\n"


@pytest.fixture(scope="module")
def server(serve):
    return serve("--token", TOKEN, viewer=True)


@pytest.fixture(scope="module")
def client_package(server, tmp_path_factory):
    """The generated package, imported from a temporary folder."""
    where = tmp_path_factory.mktemp("client")
    (where / "openapi.json").write_bytes(server.http.get("/openapi.json").content)
    (where / "config.yaml").write_text(CONFIG)
    p = subprocess.run([sys.executable, "-m", "openapi_python_client", "generate", "--path", "openapi.json",
                        "--output-path", "eadc_client", "--meta", "none", "--config", "config.yaml"],
                       cwd=where, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    # a schema the generator cannot read is dropped with a warning: none may be
    assert "Warning" not in p.stdout + p.stderr, p.stdout + p.stderr
    sys.path.insert(0, str(where))
    try:
        yield importlib.import_module("eadc_client")
    finally:
        sys.path.remove(str(where))
        for name in [m for m in sys.modules if m == "eadc_client" or m.startswith("eadc_client.")]:
            del sys.modules[name]


def test_a_generated_client_drives_a_run_a_replay_and_a_download(server, client_package, tmp_path):
    from eadc_client import AuthenticatedClient, Client
    from eadc_client.api.recordings import download_recording, get_recording, get_recording_signals, \
        replay_recording
    from eadc_client.api.runs import get_run, start_run
    from eadc_client.models import RecordingDetail, ReplayRequest, ReplayStarted, RunRequest, RunStatus

    anonymous = Client(base_url=server.url)
    refused = start_run.sync_detailed(client=anonymous, body=RunRequest(preset="sim3"))
    assert refused.status_code == 401

    client = AuthenticatedClient(base_url=server.url, token=TOKEN, timeout=30.0)
    body = RunRequest.from_dict({"preset": "sim3", "overrides": {"duration": 1}})
    started = start_run.sync(client=client, body=body)
    assert isinstance(started, RunStatus) and started.preset == "sim3"
    deadline = time.monotonic() + 60
    while (run := get_run.sync(started.id, client=client)).state not in ("completed", "stopped", "aborted", "failed"):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert run.state == "completed" and run.safety.max_error > 0 and run.stop_plan.hold_s == 0.5
    rec_id = run.recording_id

    signals = get_recording_signals.sync(rec_id, client=client, points=100)
    assert len(signals.t) <= 50 and len(signals.signals["tau_hat"].max_) == len(signals.t)

    replay = replay_recording.sync(rec_id, client=client, body=ReplayRequest(fastest=True))
    assert isinstance(replay, ReplayStarted) and replay.fastest and replay.viewer.grpc_port > 0
    deadline = time.monotonic() + 60
    while (detail := get_recording.sync(rec_id, client=client)).replays[0].state == "replaying":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    assert isinstance(detail, RecordingDetail) and detail.replays[0].state == "done"
    assert detail.replays[0].rerun_recording_id.startswith(run.id)

    file = download_recording.sync(rec_id, client=client)
    path = tmp_path / f"{rec_id}.mcap"
    path.write_bytes(file.payload.read())
    with path.open("rb") as f:
        steps = sum(1 for _ in make_reader(f).iter_messages(topics=["/eadc/signals"]))
    assert steps == 1000
