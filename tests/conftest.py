"""What every test module shares: the real ``eadc serve`` per set of flags,
a headless Chromium with a fresh page per test, and the ground motions
beside the checkout.  Helpers live in tests/support/ (a package; no
test module imports another)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"
GROUND_MOTIONS = SHARED / "data" / "ground-motions"
CHROMIUM = Path("/usr/bin/chromium")


def pytest_configure(config):
    """Under pytest-xdist, the controller compiles numba's kernels before
    the workers start (``compile_kernels_once``)."""
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        compile_kernels_once()


def compile_kernels_once() -> None:
    """A short run of every preset and compensator kind, so the kernels are
    in numba's cache (beside the sources) before any worker needs them:
    on a fresh checkout each worker, and each server it starts, would
    otherwise compile the same kernels at the same time on two cores.  The
    kernels no preset reaches are compiled meanwhile in a second process
    (tests/support/kernels.py), on the other core; then a new process
    loads them all once more, compiling any entry the two lost to each
    other's saves.  A failure here only costs that time: the tests find
    it themselves."""
    import os
    import subprocess
    import warnings

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(Path(__file__).parent)])}
    rest = subprocess.Popen([sys.executable, "-m", "support.kernels"], cwd=Path(__file__).parent, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        from support.kernels import presets

        presets()
    except Exception as exc:  # noqa: BLE001 - the tests will say what is wrong
        warnings.warn(f"compiling the kernels before the workers failed: {exc!r}", stacklevel=1)
    _, err = rest.communicate()
    if rest.returncode != 0:
        warnings.warn(f"compiling the other kernels (tests/support/kernels.py) failed: {err[-2000:]}", stacklevel=1)
    # all again, in a new process alone: the two processes save some kernels'
    # cache indexes at once (a kernel with several signatures, a callee
    # compiled into callers of both), and the last to save drops the other's
    # entries; a server that then needs one compiles it inside a run,
    # holding the GIL (most likely why, in a clean clone's CI, a live
    # stream's client closed mid-run).  A process that has them in memory
    # would not see them missing on disk; from a complete cache this pass
    # only loads them
    again = subprocess.run([sys.executable, "-m", "support.kernels", "--all"], cwd=Path(__file__).parent, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if again.returncode != 0:
        warnings.warn(f"checking the kernels' cache (tests/support/kernels.py --all) failed: {again.stderr[-2000:]}",
                      stacklevel=1)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under pytest-xdist, a test marked ``alone`` runs with no other test
    beside it (tests/support/sharing.py)."""
    from support.sharing import machine_share

    def alone(it) -> bool:
        return it is not None and it.get_closest_marker("alone") is not None

    with machine_share(item.config, alone(item), next_alone=alone(nextitem)):
        yield


@pytest.fixture
def ground_motions() -> Path:
    if not GROUND_MOTIONS.is_dir():
        pytest.skip("../shared/data/ground-motions is not beside this checkout")
    return GROUND_MOTIONS


class Servers:
    """Real ``eadc serve`` processes (tests/support/serving.py), started on
    first use.

    A shared server (no ``recordings`` folder given) is started once per set
    of flags and lives for the session: starting one costs seconds (a
    process that imports numba and Rerun), and most modules only need one
    that answers.  Each module gets it settled, as a fresh one would be: no
    run active, no trip latched.  A module whose tests count or prepare
    what is in the folder passes ``recordings`` (its own folder) and gets a
    server of its own, stopped at the end of that module."""

    def __init__(self, tmp_path_factory):
        self.tmp = tmp_path_factory
        self.shared: dict[tuple, object] = {}
        self.own: list = []

    def __call__(self, *flags: str, viewer: bool = False, recordings: Path | None = None):
        from support.serving import Server, free_port

        ports = ("--grpc-port", str(free_port()), "--web-port", str(free_port())) if viewer else ()
        if recordings is not None:
            srv = Server(recordings, *flags, *ports, viewer=viewer)
            self.own.append(srv)
            return srv
        key = (flags, viewer)
        if key not in self.shared:
            self.shared[key] = Server(self.tmp.mktemp("serve") / "recordings", *flags, *ports, viewer=viewer)
        else:
            self.shared[key].settle()
        return self.shared[key]

    def close_own(self) -> None:
        while self.own:
            self.own.pop().close()

    def close_all(self) -> None:
        self.close_own()
        for srv in self.shared.values():
            srv.close()


@pytest.fixture(scope="session")
def serve(tmp_path_factory):
    """A factory: ``serve(*flags, viewer=False, recordings=None)`` is a real
    ``eadc serve`` on a loopback port with those flags (and, with the viewer,
    free ports for it); see ``Servers`` for what is shared."""
    servers = Servers(tmp_path_factory)
    yield servers
    servers.close_all()


@pytest.fixture(scope="module", autouse=True)
def _own_servers_end_with_their_module(serve):
    yield
    serve.close_own()


@pytest.fixture(scope="module")
def server(serve):
    """The server of ``eadc serve`` with no flags (no viewer), shared by every
    module that needs nothing more; a module that needs flags overrides it."""
    return serve()


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium, Debian's, through playwright (never `playwright
    install`); each test gets a fresh context and page.

    One per module, not per session: while playwright's sync API is open its
    event loop counts as running, so a later module's ``asyncio.run`` (the
    stream and guard tests) would fail.  Starting it costs about 1 s."""
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed at /usr/bin/chromium (apt-get install chromium; "
                    "never `playwright install`)")
    from playwright.sync_api import sync_playwright

    from support.browser import CHROMIUM_ARGS

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    """A fresh context and page; any JavaScript error on it fails the test."""
    from support.browser import VIEWPORT

    context = browser.new_context(viewport=VIEWPORT)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    yield pg
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"
