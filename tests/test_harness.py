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


SHARING_CONFTEST = '''
import sys
sys.path.insert(0, {tests!r})
import pytest
from support.sharing import machine_share

def alone(it):
    return it is not None and it.get_closest_marker("alone") is not None

@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    with machine_share(item.config, alone(item), next_alone=alone(nextitem)):
        yield
'''

SHARING_TESTS = '''
import os, time
import pytest

def _stay(name):
    start = time.monotonic()
    time.sleep(0.4)
    with open(os.path.join({log!r}, name), "w") as f:
        f.write(f"{{start}} {{time.monotonic()}}")

@pytest.mark.alone
@pytest.mark.parametrize("i", range(3))
def test_alone(i):
    _stay(f"alone-{{i}}")

@pytest.mark.parametrize("i", range(6))
def test_shared(i):
    _stay(f"shared-{{i}}")
'''


def _share_run(tmp_path, files: dict[str, str], *args) -> dict[str, tuple[float, float]]:
    """Run the test ``files`` (name: source with ``{log}``) on 3 xdist
    workers under the suite's sharing hook; each test's (start, end)."""
    import os
    import subprocess
    import sys

    log = tmp_path / "log"
    log.mkdir()
    (tmp_path / "conftest.py").write_text(SHARING_CONFTEST.format(tests=str(Path(__file__).parent)))
    for name, source in files.items():
        (tmp_path / name).write_text(source.format(log=str(log)))
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    alone: alone\n")
    # only xdist of the installed plugins: hypothesis' and schemathesis' cost seconds per worker
    env = {**os.environ, "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1"}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "3", "-p", "xdist", "-p", "no:cacheprovider",
                           *args, str(tmp_path)], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    return {p.name: tuple(map(float, p.read_text().split())) for p in log.iterdir()}


def _overlap(a, b) -> bool:
    return a[0] < b[1] and b[0] < a[1]


def test_alone_tests_in_a_row_keep_the_machine_between_them(tmp_path):
    """A worker whose next test is ``alone`` too keeps the machine: no
    shared test runs in the gap between two ``alone`` tests of a module
    (else each of them would wait again for the shared tests that slipped
    in, with the other cores idle behind the turnstile)."""
    stay = SHARING_TESTS[:SHARING_TESTS.index("@pytest.mark.alone")]
    alone = stay + "@pytest.mark.alone\n@pytest.mark.parametrize('i', range(4))\n" \
                   "def test_alone(i):\n    _stay(f'alone-{{i}}')\n"
    shared = stay + "@pytest.mark.parametrize('i', range(8))\ndef test_shared(i):\n    _stay(f'{NAME}-{{i}}')\n"
    spans = _share_run(tmp_path, {"test_a.py": shared.replace("{NAME}", "a"), "test_b.py": alone,
                                  "test_c.py": shared.replace("{NAME}", "c")}, "--dist", "loadfile")
    assert len(spans) == 20
    block = [s for n, s in spans.items() if n.startswith("alone")]
    block = (min(s[0] for s in block), max(s[1] for s in block))
    beside = sorted(n for n, s in spans.items() if not n.startswith("alone") and _overlap(block, s))
    assert not beside, f"{beside} ran between the alone tests"


def test_an_alone_test_runs_with_no_other_beside_it_and_shared_ones_overlap(tmp_path):
    """Under pytest-xdist (the README's command) a test marked ``alone``
    holds the machine: no other test's span overlaps its span, while the
    shared tests do run side by side (else -n would gain nothing)."""
    spans = _share_run(tmp_path, {"test_share.py": SHARING_TESTS})
    assert len(spans) == 9
    for name, span in spans.items():
        if name.startswith("alone"):
            beside = [other for other, s in spans.items() if other != name and _overlap(span, s)]
            assert not beside, f"{name} ran beside {beside}"
    shared = [s for n, s in spans.items() if n.startswith("shared")]
    assert any(_overlap(a, b) for i, a in enumerate(shared) for b in shared[i + 1:]), \
        "no two shared tests ran side by side"
