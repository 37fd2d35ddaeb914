"""Files the server serves (item 5): only regular files of the recordings
folder, never through a symbolic link; no download of a file being
written (409), and every download a snapshot whose length is the one
declared.  Against a real ``eadc serve``, read back with the stock ``mcap``
reader."""
from __future__ import annotations

import io
import os
import threading
import time

import pytest
from mcap.reader import make_reader


SECRET = "root:x:0:0:this line must never be served"


@pytest.fixture(scope="module")
def finished(server) -> dict:
    """A completed sim3 run of 2 s and its status."""
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 2}})
    assert r.status_code == 201, r.text
    done = server.wait_for(r.json()["id"])
    assert done["state"] == "completed"
    return done


def steps(data: bytes) -> int:
    reader = make_reader(io.BytesIO(data))
    return sum(1 for _ in reader.iter_messages(topics=["/eadc/signals"]))


def test_a_symbolic_link_out_of_the_folder_is_never_served(server, finished, tmp_path):
    secret = tmp_path / "passwd"
    secret.write_text(SECRET + "\n")
    (server.recordings / "leak.mcap").symlink_to(secret)
    inside = server.recordings / "inside.mcap"       # even a link to a real recording of the folder
    inside.symlink_to(server.recordings / f"{finished['recording_id']}.mcap")
    try:
        listed = {r["id"]: r for r in server.http.get("/api/recordings").json()}
        assert listed["leak"]["state"] == "unreadable" and "symbolic link" in listed["leak"]["error"]
        for path in ("/api/recordings/leak/mcap", "/api/recordings/leak", "/api/recordings/leak/report/tracking.png"):
            r = server.http.get(path)
            assert r.status_code == 403, path
            assert SECRET not in r.text and "symbolic link" in r.json()["detail"], path
        assert server.http.post("/api/recordings/leak/replay").status_code == 403
        assert server.http.delete("/api/recordings/leak").status_code == 403
        assert secret.read_text() == SECRET + "\n" and (server.recordings / "leak.mcap").is_symlink()
        assert server.http.get("/api/recordings/inside/mcap").status_code == 403
        assert server.http.get(f"/api/recordings/{finished['recording_id']}/mcap").status_code == 200
    finally:
        (server.recordings / "leak.mcap").unlink()
        inside.unlink(missing_ok=True)


def test_a_folder_named_like_a_recording_is_not_a_recording(server):
    (server.recordings / "odd.mcap").mkdir()
    try:
        listed = {r["id"]: r for r in server.http.get("/api/recordings").json()}
        assert listed["odd"]["state"] == "unreadable" and "not a regular file" in listed["odd"]["error"]
        assert server.http.get("/api/recordings/odd/mcap").status_code == 403
    finally:
        (server.recordings / "odd.mcap").rmdir()


def test_the_file_of_a_running_run_is_not_downloaded_until_it_ends(server, finished):
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"mode": "realtime", "duration": 60}})
    assert r.status_code == 201, r.text
    run = r.json()
    try:
        deadline = time.monotonic() + 30
        while server.http.get(f"/api/runs/{run['id']}").json()["steps"] < 100:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        for _ in range(5):
            r = server.http.get(f"/api/recordings/{run['id']}/mcap")
            assert r.status_code == 409
            detail = r.json()["detail"]
            assert run["id"] in detail and f"/api/runs/{run['id']}/stop" in detail
        assert server.http.get(f"/api/recordings/{run['id']}/report/estimates.png").status_code == 409
    finally:
        stopped = server.http.post(f"/api/runs/{run['id']}/stop").json()
    assert stopped["state"] == "stopped"
    for _ in range(5):      # once ended: whole, with the length it declares, every step readable
        r = server.http.get(f"/api/recordings/{run['id']}/mcap")
        assert r.status_code == 200 and int(r.headers["content-length"]) == len(r.content)
        assert len(r.content) == (server.recordings / f"{run['id']}.mcap").stat().st_size
        assert steps(r.content) == stopped["steps"]


def test_a_download_is_a_snapshot_of_the_file_when_it_was_opened(server):
    """Another program appends to a file of the folder during a download:
    the answer is the file as it was when opened, with the length it
    declared (the file is larger than the socket buffers, so the server is
    still reading it when it grows)."""
    grows = server.recordings / "growing.mcap"
    original = os.urandom((24 << 20) + 12345)
    grows.write_bytes(original)
    try:
        with server.http.stream("GET", "/api/recordings/growing/mcap") as r:
            assert r.status_code == 200
            assert int(r.headers["content-length"]) == len(original)
            parts = r.iter_bytes()
            got = [next(parts)]
            with grows.open("ab") as f:
                f.write(os.urandom(8 << 20))
            got.extend(parts)
        got = b"".join(got)
        assert len(got) == len(original) and got == original
    finally:
        grows.unlink()


def test_concurrent_downloads_of_a_finished_file_are_all_whole(server, finished):
    rec = finished["recording_id"]
    size = (server.recordings / f"{rec}.mcap").stat().st_size
    results = []

    def get():
        import httpx
        with httpx.Client(base_url=server.url, timeout=30) as http:
            r = http.get(f"/api/recordings/{rec}/mcap")
            results.append((r.status_code, len(r.content), int(r.headers["content-length"])))
    threads = [threading.Thread(target=get) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [(200, size, size)] * 5
