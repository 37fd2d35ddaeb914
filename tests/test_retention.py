"""Retention: archive or delete recordings older than N days or beyond a
size budget, from the API and ``eadc retention``, never the one being
written; a server over its --budget-mb refuses a start (507) saying how to
free space."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from support.app import InProcess
from support.recordings import write_recording
from support.serving import REPO, Server

DAY_NS = 86_400 * 10**9
NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}


def old_and_new(folder, now_ns):
    """rec-0 .. rec-5 started 50, 40, ... 0 days ago; notes on rec-1."""
    for i in range(6):
        write_recording(folder, f"rec-{i}", start_ns=now_ns - (50 - 10 * i) * DAY_NS)
    (folder / "rec-1.notes.json").write_text('{"text": "keep with it", "updated_at": null}')


def ids(srv) -> set[str]:
    return {r["id"] for r in srv.http.get("/api/recordings", params={"limit": 500}).json()["items"]}


@pytest.mark.slow
def test_the_api_archives_old_recordings_and_deletes_beyond_a_budget_never_the_running_one(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    old_and_new(folder, time.time_ns())
    srv = InProcess(folder)
    try:
        r = srv.http.post("/api/recordings/retention", json={"older_than_days": 25, "dry_run": True})
        assert r.status_code == 200, r.text
        assert r.json()["ids"] == ["rec-0", "rec-1", "rec-2"] and len(ids(srv)) == 6     # nothing done
        r = srv.http.post("/api/recordings/retention", json={"older_than_days": 25})
        assert r.json()["ids"] == ["rec-0", "rec-1", "rec-2"]
        archive = folder / "archive"
        assert sorted(p.name for p in archive.iterdir()) == ["rec-0.mcap", "rec-1.mcap", "rec-1.notes.json",
                                                             "rec-2.mcap"]
        assert ids(srv) == {"rec-3", "rec-4", "rec-5"}

        size = (folder / "rec-3.mcap").stat().st_size
        r = srv.http.post("/api/recordings/retention", json={"budget_mb": 1.5 * size / 1e6, "action": "delete"})
        assert r.json()["ids"] == ["rec-3", "rec-4"] and ids(srv) == {"rec-5"}
        assert not (folder / "rec-3.mcap").exists() and not (archive / "rec-3.mcap").exists()

        run = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {
            "mode": "realtime", "duration": 60, **NO_WATCHDOG}}, timeout=120).json()   # a cold loop loads first
        try:
            deadline = time.monotonic() + 60
            while (folder / f"{run['recording_id']}.mcap") not in set(folder.iterdir()) or \
                    run["recording_id"] not in ids(srv):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            r = srv.http.post("/api/recordings/retention", json={"budget_mb": 0, "action": "delete"})
            assert r.json()["ids"] == ["rec-5"]           # everything but the file being written
            assert ids(srv) == {run["recording_id"]}
        finally:
            srv.http.post(f"/api/runs/{run['id']}/stop")
        r = srv.http.post("/api/recordings/retention", json={})
        assert r.status_code == 422 and "older_than_days" in r.text
    finally:
        srv.close()


def test_a_server_over_its_budget_refuses_a_start_and_says_how_to_free_space(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    old_and_new(folder, time.time_ns())
    # a real server, as before: in process the index's journal can still be in the folder when it is listed
    srv = Server(folder, "--budget-mb", "0.001")
    try:
        before = sorted(p.name for p in folder.iterdir())
        r = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}})
        assert r.status_code == 507, r.text
        detail = r.json()["detail"]
        assert "--budget-mb" in detail and "/api/recordings/retention" in detail and "eadc retention" in detail
        assert sorted(p.name for p in folder.iterdir()) == before
        srv.http.post("/api/recordings/retention", json={"budget_mb": 0, "action": "delete"})
        r = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}})
        assert r.status_code == 201, r.text
    finally:
        srv.close()


@pytest.mark.slow
def test_eadc_retention_archives_or_deletes_and_leaves_a_file_that_may_be_written(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    old_and_new(folder, time.time_ns())
    cut = folder / "cut.mcap"                       # no end record, just written: a run may be on it
    data = (folder / "rec-0.mcap").read_bytes()
    cut.write_bytes(data[:len(data) // 2])

    def eadc(*args):
        return subprocess.run([sys.executable, "-m", "server.cli", "retention", str(folder), *args],
                              cwd=REPO, capture_output=True, text=True)
    p = eadc("--older-than-days", "25", "--dry-run")
    assert p.returncode == 0 and p.stdout.split() == ["rec-0", "rec-1", "rec-2"], p.stderr
    assert "left alone: cut" in p.stderr and len(list(folder.glob("*.mcap"))) == 7
    p = eadc("--older-than-days", "25", "--archive", str(tmp_path / "cold"))
    assert p.returncode == 0 and sorted(x.name for x in (tmp_path / "cold").iterdir()) == [
        "rec-0.mcap", "rec-1.mcap", "rec-1.notes.json", "rec-2.mcap"]
    p = eadc("--budget-mb", "0", "--delete")
    assert p.returncode == 0 and sorted(x.name for x in folder.glob("*.mcap")) == ["cut.mcap"]
    assert eadc().returncode == 2
