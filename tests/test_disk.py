"""A recordings folder that cannot take a run (item 3, the server's part):
nearly full -> 507, read-only -> 503, full in the middle of a run -> the
run ends and the server goes on serving.  No refused start leaves a file.

Real file systems, not chmod (CI runs as root, which chmod does not stop):
a tiny tmpfs, remounted read-only.  Mounting needs root (or CAP_SYS_ADMIN);
where it is not permitted the tests are skipped and say so."""
from __future__ import annotations

import os
import subprocess
import time

import pytest

from support.app import InProcess

from server.index import INDEX_NAME

SHORT = {"preset": "sim3", "overrides": {"duration": 0.5}}


def _mount(*args: str) -> None:
    p = subprocess.run(["mount", *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise OSError(p.stderr.strip() or f"mount exited with {p.returncode}")


@pytest.fixture
def tmpfs(tmp_path):
    """A factory: ``tmpfs(size)`` mounts a tmpfs of that size and returns its folder."""
    mounted = []

    def make(size: str):
        folder = tmp_path / f"rec-{len(mounted)}"
        folder.mkdir()
        try:
            _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder))
        except (OSError, FileNotFoundError) as exc:
            pytest.skip(f"cannot mount a tmpfs here ({exc}): these tests need root or CAP_SYS_ADMIN")
        mounted.append(folder)
        return folder

    yield make
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def files(folder) -> list[str]:
    """What runs left in the folder (the server's own index of it aside)."""
    return sorted(n for n in os.listdir(folder) if not n.startswith(INDEX_NAME))


def test_a_nearly_full_folder_refuses_a_start_with_507(tmpfs):
    folder = tmpfs("8m")
    srv = InProcess(folder, min_free_mb=16)
    try:
        r = srv.http.post("/api/runs", json=SHORT)
        assert r.status_code == 507, r.text
        detail = r.json()["detail"]
        assert str(folder) in detail and "MB free" in detail and "--min-free-mb" in detail
        assert files(folder) == []                                  # no 0-byte file, no probe left
        health = srv.http.get("/api/health")
        assert health.status_code == 200 and health.json()["active_run"] is None
        assert srv.http.get("/api/runs").json() == []
    finally:
        srv.close()


def test_a_read_only_folder_refuses_a_start_with_503_until_it_is_writable(tmpfs):
    folder = tmpfs("64m")
    srv = InProcess(folder, min_free_mb=1)
    try:
        _mount("-o", "remount,ro", str(folder))
        r = srv.http.post("/api/runs", json=SHORT)
        assert r.status_code == 503, r.text
        detail = r.json()["detail"]
        assert str(folder) in detail and "Read-only file system" in detail
        assert files(folder) == []
        _mount("-o", "remount,rw", str(folder))
        r = srv.http.post("/api/runs", json=SHORT)                # the same server, once writable
        assert r.status_code == 201, r.text
        assert srv.wait_for(r.json()["id"])["state"] == "completed"
        assert files(folder) == [f"{r.json()['id']}.mcap"]
    finally:
        srv.close()


def test_a_disk_that_fills_during_a_run_ends_it_and_the_server_goes_on(tmpfs):
    """case1 records about 18 MB; the folder holds 3 MB.  The run must end
    (not stay 'running'), the server must keep answering, and the next
    start is refused with 507 without leaving a file."""
    folder = tmpfs("3m")
    srv = InProcess(folder, min_free_mb=1)
    try:
        r = srv.http.post("/api/runs", json={"preset": "case1"})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        done = srv.wait_for(run_id, timeout=60)
        assert done["state"] in ("failed", "aborted"), done
        assert "No space left on device" in (done["reason"] or ""), done["reason"]
        assert srv.http.get("/api/health").json()["active_run"] is None
        listed = srv.http.get("/api/recordings")
        assert listed.status_code == 200 and [x["id"] for x in listed.json()] == [run_id]
        before = files(folder)
        r = srv.http.post("/api/runs", json=SHORT)
        assert r.status_code == 507, r.text
        assert files(folder) == before                              # nothing new, no 0-byte file
        deadline = time.monotonic() + 5     # and the server still serves everything else
        while srv.http.get("/api/presets").status_code != 200:
            assert time.monotonic() < deadline
    finally:
        srv.close()
