"""What the browser tests share: Debian's Chromium through playwright (never
`playwright install`), a real server, a fresh page that fails its test on
any JavaScript error, and the dashboard's fields."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed at /usr/bin/chromium (apt-get install chromium; "
                "never `playwright install`)", allow_module_level=True)

from playwright.sync_api import Page, expect, sync_playwright  # noqa: E402

import serving  # noqa: E402
from serving import REPO  # noqa: E402
ARTIFACTS = REPO / "tests" / "artifacts"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1440, "height": 1000}


class Server(serving.Server):
    """The dashboard's server, with what its tests ask of it."""

    def runs(self) -> list[dict]:
        return self.http.get("/api/runs").json()

    def recordings_ids(self) -> list[str]:
        return [r["id"] for r in self.http.get("/api/recordings").json()]

    def wait_until_idle(self, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        while self.http.get("/api/health").json()["active_run"] and time.monotonic() < deadline:
            time.sleep(0.05)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("recordings"))
    yield srv
    srv.close()


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    """A fresh page; any JavaScript error on it fails the test."""
    context = browser.new_context(viewport=VIEWPORT)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    yield pg
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def open_dashboard(page: Page, server: Server, preset: str = "sim3", acknowledge: bool = True) -> None:
    """The console on ``preset``; ``acknowledge``: a trip an earlier test left latched is
    acknowledged first, so Start is free (tests of the latch pass False)."""
    if acknowledge:
        server.http.post("/api/alarms/ack")
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready=true]", timeout=15_000)
    page.select_option("[data-testid=preset]", preset)
    expect(page.get_by_test_id("preset-description")).not_to_be_empty()


def field(page: Page, key: str):
    return page.get_by_test_id(f"field-{key}")


def field_error(page: Page, key: str):
    return page.get_by_test_id(f"error-{key}")


def no_watchdog(page: Page) -> None:
    """A realtime run about something else than the watchdog: the machine is shared."""
    field(page, "max_consecutive_overruns").fill("0")
    field(page, "max_overrun_fraction").fill("1")


def blue_pixels(page: Page, plot_id: str) -> int:
    """Pixels of the plot's first series colour (#1f77b4) on its canvas."""
    return page.evaluate("""(id) => {
        const c = document.querySelector(`#${id} canvas`);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i + 3] > 0 && d[i + 2] > 120 && d[i + 2] - d[i] > 80 && d[i + 1] > 70 && d[i + 1] < 160) n++;
        return n;
    }""", plot_id)


