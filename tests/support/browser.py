"""What the browser tests share beside conftest.py's ``browser`` and ``page``
fixtures: Debian's Chromium through playwright (never `playwright install`),
the dashboard's fields, and screenshots for tests/artifacts and docs/."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed at /usr/bin/chromium (apt-get install chromium; "
                "never `playwright install`)", allow_module_level=True)

from playwright.sync_api import Page, expect  # noqa: E402

from support.serving import REPO, Server  # noqa: E402

ARTIFACTS = REPO / "tests" / "artifacts"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1440, "height": 1000}

__all__ = ["ARTIFACTS", "CHROMIUM", "CHROMIUM_ARGS", "VIEWPORT", "Page", "Server", "blue_pixels", "expect",
           "field", "field_error", "no_watchdog", "open_dashboard", "shot"]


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


def shot(locator, name: str) -> None:
    """A screenshot in tests/artifacts, and in docs/ when asked (EADC_UPDATE_DOCS=1)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    locator.screenshot(path=str(ARTIFACTS / name))
    if os.environ.get("EADC_UPDATE_DOCS") == "1":
        (REPO / "docs" / name).write_bytes((ARTIFACTS / name).read_bytes())
