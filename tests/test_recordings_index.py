"""The recordings index (``server.index``) against the app (in process
where no socket matters; a real server where one is killed): pages,
sorts, filters and the total, reconciled with the folder when files are
copied in, deleted or replaced by hand, and true after ``kill -9`` at the
points that matter (during a run, during a rebuild, a damaged or older
index).  Every row is compared with what ``engine.recording.summary``
reads from its file."""
from __future__ import annotations

import shutil
import sqlite3
import time
import warnings
from pathlib import Path

import pytest

from engine.recording import RecordingWarning, summary
from support.recordings import T0_NS, write_recording
from support.app import InProcess
from support.serving import Api, Server

from server.index import INDEX_NAME, SCHEMA_VERSION

NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}   # a loaded machine


def every_row(srv: Api, **params) -> list[dict]:
    """Every row, page after page of 3 (so paging is exercised)."""
    rows, cursor = [], None
    while True:
        r = srv.http.get("/api/recordings", params={"limit": 3, **params, **({"cursor": cursor} if cursor else {})})
        assert r.status_code == 200, r.text
        page = r.json()
        rows += page["items"]
        cursor = page["next_cursor"]
        if cursor is None:
            assert page["total"] == len(rows)
            return rows


def assert_true_to_the_files(srv: Api) -> None:
    """One row per .mcap file, each saying what the file says."""
    rows = {r["id"]: r for r in every_row(srv)}
    files = sorted(p.stem for p in srv.recordings.glob("*.mcap"))
    assert sorted(rows) == files
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        for rec_id, row in rows.items():
            s = summary(srv.recordings / f"{rec_id}.mcap")
            assert (row["state"], row["n_steps"], row["preset"], row["size_bytes"]) == \
                (s["state"], s["n_steps"], s["preset"], s["size_bytes"]), rec_id


@pytest.fixture
def folder(tmp_path) -> Path:
    """Nine recordings: three presets, two compensators, three states, one a minute apart."""
    rec = tmp_path / "recordings"
    rec.mkdir()
    for i in range(9):
        preset = ("sim1", "sim2", "sim3")[i % 3]
        comp = {"compensator": {"kind": "none" if i % 2 else "eadc"}}
        write_recording(rec, f"rec-{i}", preset, comp, start_ns=T0_NS + i * 60 * 10**9,
                        state=("completed", "stopped", "aborted")[i % 3],
                        metrics={"nrms_pct": float((i * 7) % 9), "delay_ms": 2.0 + i})
    return rec


def test_pages_sort_filter_and_count_on_the_server(folder):
    srv = InProcess(folder)
    try:
        rows = every_row(srv)
        assert [r["id"] for r in rows] == [f"rec-{i}" for i in range(8, -1, -1)]       # newest first
        assert [r["id"] for r in every_row(srv, sort="start")] == [f"rec-{i}" for i in range(9)]
        by_nrms = every_row(srv, sort="nrms_pct")
        assert [r["metrics"]["nrms_pct"] for r in by_nrms] == sorted(r["metrics"]["nrms_pct"] for r in rows)
        by_delay = every_row(srv, sort="-delay_ms")
        assert [r["id"] for r in by_delay] == [f"rec-{i}" for i in range(8, -1, -1)]

        sim2 = every_row(srv, preset="sim2", sort="id")
        assert [r["id"] for r in sim2] == ["rec-1", "rec-4", "rec-7"]
        none_stopped = every_row(srv, compensator="none", state="stopped")
        assert {r["id"] for r in none_stopped} == {"rec-1", "rec-7"}
        window = every_row(srv, since="2026-01-01T00:02:00Z", until="2026-01-01T00:05:00+00:00", sort="start")
        assert [r["id"] for r in window] == ["rec-2", "rec-3", "rec-4"]

        page = srv.http.get("/api/recordings", params={"limit": 4, "preset": "sim3"}).json()
        assert page["total"] == 3 and page["next_cursor"] is None
        assert page["facets"]["preset"] == ["sim1", "sim2", "sim3"]
        assert page["facets"]["compensator"] == ["eadc", "none"]

        # q: text in the id, the notes and the preset
        assert srv.http.post("/api/recordings/rec-5/notes", json={"text": "Specimen B, re-shimmed"}).status_code == 200
        assert [r["id"] for r in every_row(srv, q="specimen b")] == ["rec-5"]
        assert [r["id"] for r in every_row(srv, q="rec-3")] == ["rec-3"]
        assert len(every_row(srv, q="sim1")) == 3
        assert every_row(srv, q="100%_") == []       # LIKE's wildcards are text here

        # the old answer: a plain list, newest first
        old = srv.http.get("/api/recordings").json()
        assert isinstance(old, list) and [r["id"] for r in old] == [r["id"] for r in rows]
        assert next(r for r in old if r["id"] == "rec-5")["notes"] == "Specimen B, re-shimmed"

        for params, key in (({"sort": "colour"}, "query.sort"), ({"since": "last week"}, "query.since"),
                            ({"cursor": "not-a-cursor"}, "query.cursor"), ({"limit": 0}, "query.limit")):
            r = srv.http.get("/api/recordings", params=params)
            assert r.status_code == 422 and r.json()["detail"][0]["key"] == key, (params, r.text)
        cursor = srv.http.get("/api/recordings", params={"limit": 2, "sort": "id"}).json()["next_cursor"]
        r = srv.http.get("/api/recordings", params={"limit": 2, "sort": "-id", "cursor": cursor})
        assert r.status_code == 422 and "sort" in r.json()["detail"][0]["message"]

        schema = srv.http.get("/openapi.json").json()
        answer = schema["paths"]["/api/recordings"]["get"]["responses"]["200"]["content"]["application/json"]
        assert "RecordingPage" in str(answer)
        page_schema = schema["components"]["schemas"]["RecordingPage"]
        assert {"items", "total", "next_cursor", "facets"} <= set(page_schema["properties"])
    finally:
        srv.close()


def test_files_copied_deleted_and_replaced_by_hand_are_seen(folder, tmp_path):
    srv = InProcess(folder, index_sweep_s=0.2)
    try:
        assert_true_to_the_files(srv)
        shutil.copy(folder / "rec-0.mcap", folder / "copied.mcap")          # copied in
        (folder / "rec-1.mcap").unlink()                                    # deleted
        other = write_recording(tmp_path, "other", "case1", start_ns=T0_NS + 3600 * 10**9)
        shutil.move(other, folder / "rec-2.mcap")                           # replaced by a rename
        ids = [r["id"] for r in every_row(srv)]
        assert "copied" in ids and "rec-1" not in ids
        assert next(r for r in every_row(srv) if r["id"] == "rec-2")["preset"] == "case1"
        assert_true_to_the_files(srv)

        # rewritten in place (cp over it): the page checks each row it answers
        (folder / "rec-3.mcap").write_bytes((folder / "rec-2.mcap").read_bytes())
        # (one page: a row read again moves to where its new start sorts, behind a cursor already given)
        shown = srv.http.get("/api/recordings", params={"limit": 500}).json()["items"]
        assert next(r for r in shown if r["id"] == "rec-3")["preset"] == "case1"
        # a filter sees it once the background sweep has been (every 0.2 s here)
        deadline = time.monotonic() + 30
        while {r["id"] for r in every_row(srv, preset="case1")} != {"rec-2", "rec-3"}:
            assert time.monotonic() < deadline, every_row(srv, preset="case1")
            time.sleep(0.1)
        # notes edited by hand, in place
        (folder / "rec-4.notes.json").write_text('{"text": "by hand", "updated_at": null}')
        shown = srv.http.get("/api/recordings", params={"limit": 500}).json()["items"]
        assert next(r for r in shown if r["id"] == "rec-4")["notes"] == "by hand"
        assert_true_to_the_files(srv)
    finally:
        srv.close()


@pytest.mark.slow
def test_a_run_written_then_killed_leaves_a_row_that_says_incomplete(folder):
    srv = Server(folder)
    try:
        r = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {
            "mode": "realtime", "duration": 60, **NO_WATCHDOG}})
        assert r.status_code == 201, r.text
        rec_id = r.json()["recording_id"]
        deadline = time.monotonic() + 60
        while srv.http.get(f"/api/runs/{r.json()['id']}").json()["simulated_s"] < 1.5:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        listed = srv.http.get("/api/recordings", params={"state": "running"}).json()
        assert [x["id"] for x in listed["items"]] == [rec_id]
        while True:          # the index's writer thread has put the row in the file
            with sqlite3.connect(folder / INDEX_NAME) as db:
                if db.execute("SELECT state FROM recordings WHERE id = ?", (rec_id,)).fetchone() == ("running",):
                    break
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        srv.proc.kill()                 # kill -9: the run's file is cut, its row says running
        srv.proc.wait()
        srv.close()
    with sqlite3.connect(folder / INDEX_NAME) as db:
        assert db.execute("SELECT state FROM recordings WHERE id = ?", (rec_id,)).fetchone() == ("running",)
    srv = InProcess(folder)       # the restart: the same app, no process needed
    try:
        row = next(x for x in every_row(srv) if x["id"] == rec_id)
        assert row["state"] == "incomplete" and row["n_steps"] > 0
        assert every_row(srv, state="running") == []
        assert_true_to_the_files(srv)
    finally:
        srv.close()


@pytest.mark.slow
def test_a_rebuild_killed_half_way_loses_nothing(tmp_path, capsys):
    folder = tmp_path / "recordings"
    folder.mkdir()
    one = write_recording(tmp_path, "one", "sim3", steps=20)
    for i in range(1500):
        shutil.copy(one, folder / f"copy-{i:04d}.mcap")
    InProcess(folder).close()        # the app's own start; only the kill below needs a process
    said = capsys.readouterr().out
    assert "1,500 files to read" in said and "indexed the recordings folder" in said
    (folder / INDEX_NAME).unlink()                  # gone: rebuilt from the files; killed half way
    for suffix in ("-wal", "-shm"):
        Path(f"{folder / INDEX_NAME}{suffix}").unlink(missing_ok=True)
    import subprocess
    import sys
    from support.serving import REPO, free_port
    log = (tmp_path / "killed.log").open("w+")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--no-viewer", "--port", str(free_port()),
                             "--recordings", str(folder), "--campaigns", str(tmp_path / "campaigns")],
                            cwd=REPO, stdout=log, stderr=subprocess.STDOUT, env={"PYTHONUNBUFFERED": "1",
                                                                                   **__import__("os").environ})
    try:
        deadline = time.monotonic() + 60
        while "files to read" not in (tmp_path / "killed.log").read_text():
            assert time.monotonic() < deadline and proc.poll() is None, (tmp_path / "killed.log").read_text()
            time.sleep(0.005)
    finally:
        proc.kill()
        proc.wait()
        log.close()
    with sqlite3.connect(folder / INDEX_NAME) as db:
        half = db.execute("SELECT COUNT(*) FROM recordings").fetchone()[0]
    assert half < 1500, "the kill came after the rebuild: nothing tested"
    srv = InProcess(folder)
    try:
        assert f"{1500 - half:,} files to read" in capsys.readouterr().out  # only what the killed one had not stored
        assert len(every_row(srv, q="copy-1")) == 500
        assert srv.http.get("/api/recordings", params={"limit": 1}).json()["total"] == 1500
    finally:
        srv.close()


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["garbage", "older-schema", "truncated"])
def test_a_damaged_or_older_index_is_rebuilt_from_the_files(folder, damage, capsys):
    InProcess(folder).close()
    db = folder / INDEX_NAME
    if damage == "garbage":
        db.write_bytes(b"this is not a database" * 100)
    elif damage == "older-schema":
        with sqlite3.connect(db) as conn:
            conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION - 1}")
            conn.execute("UPDATE recordings SET preset = 'lie'")        # an old row must not survive
    else:
        data = db.read_bytes()
        db.write_bytes(data[:len(data) // 2])
    capsys.readouterr()
    srv = InProcess(folder)
    try:
        said = capsys.readouterr().out
        assert "9 files to read" in said, said
        assert_true_to_the_files(srv)
        assert every_row(srv, preset="lie") == []
    finally:
        srv.close()


@pytest.mark.slow
def test_an_intact_index_reads_no_file_at_start(folder, capsys):
    InProcess(folder).close()
    assert "files to read" in capsys.readouterr().out     # the first start built it
    srv = InProcess(folder)
    try:
        assert "files to read" not in capsys.readouterr().out
        assert_true_to_the_files(srv)
    finally:
        srv.close()
