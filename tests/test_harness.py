"""The test harness itself (tests/conftest.py, tests/support/): a server is
shared per set of flags and handed to each module as a fresh one would be
(no run active, no trip latched); a module's own folder gets its own
server; no test module imports another; the app in process answers as the
real server does."""
from __future__ import annotations

import ast
from pathlib import Path

from support.app import InProcess

TESTS = Path(__file__).resolve().parent
NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}   # a loaded machine
LONG = {"preset": "sim3", "overrides": {"mode": "realtime", "duration": 60, **NO_WATCHDOG}}


def test_a_server_is_shared_per_set_of_flags_and_an_own_folder_gets_its_own(serve, tmp_path):
    plain = serve()
    assert serve() is plain
    capped = serve("--max-stream-clients", "3")
    assert capped is not plain and serve("--max-stream-clients", "3") is capped
    assert capped.http.get("/api/health").json()["max_stream_clients"] == 3
    own = serve(recordings=tmp_path / "recordings")
    assert own is not plain and own.recordings == tmp_path / "recordings"
    assert serve(recordings=tmp_path / "recordings") is not own      # asked again: another one, as asked


def test_a_shared_server_is_handed_on_with_no_run_active_and_no_trip_latched(serve):
    srv = serve()
    r = srv.http.post("/api/runs", json=LONG, timeout=120)          # a cold loop loads first
    assert r.status_code == 201, r.text
    run = srv.wait_for(r.json()["id"], states=("running",))
    assert srv.http.get("/api/health").json()["active_run"] == run["id"]
    assert serve() is srv                                            # the next module's turn
    assert srv.http.get("/api/health").json()["active_run"] is None
    assert srv.http.get(f"/api/runs/{run['id']}").json()["state"] == "stopped"

    r = srv.http.post("/api/runs", json=LONG, timeout=120)
    assert r.status_code == 201, r.text
    run = srv.wait_for(r.json()["id"], states=("running",))
    srv.http.post(f"/api/runs/{run['id']}/emergency-stop")
    assert srv.http.get("/api/alarms").json()["latched"] is True
    serve()
    assert srv.http.get("/api/alarms").json()["latched"] is False


def test_no_test_module_imports_another():
    """Shared helpers live in tests/support/; a test module imported by
    another runs its module-level code twice and hides what is shared."""
    modules = {p.stem for p in TESTS.glob("test_*.py")}
    found = []
    for path in sorted(TESTS.glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            found += [f"{path.name}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in modules]
    assert found == [], "move what is shared to tests/support/: " + "; ".join(found)


def test_the_app_in_process_answers_as_the_real_server(serve, tmp_path):
    real = serve()
    inproc = InProcess(tmp_path / "recordings")
    try:
        for path in ("/api/presets", "/openapi.json", "/api/config/schema"):
            assert inproc.http.get(path).json() == real.http.get(path).json(), path
        bad = {"preset": "sim3", "overrides": {"dt": -1}}
        a, b = inproc.http.post("/api/runs", json=bad), real.http.post("/api/runs", json=bad)
        assert (a.status_code, a.json()) == (b.status_code, b.json()) and a.status_code == 422
    finally:
        inproc.close()
