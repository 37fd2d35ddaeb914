"""The Recordings tab over the index, in headless Chromium: 120 recordings,
pages of 50 asked of the server with its sort and filters, Next/Previous,
the total, and a compare selection kept across pages."""
from __future__ import annotations

import pytest

from support.browser import Page, Server, expect, open_dashboard
from support.recordings import T0_NS, write_recording

pytestmark = pytest.mark.slow   # 120 recordings paged in the browser


@pytest.fixture(scope="module")
def server(serve, tmp_path_factory):
    folder = tmp_path_factory.mktemp("recordings")
    for i in range(120):
        write_recording(folder, f"rec-{i:03d}", "sim3", {"compensator": {"kind": "none" if i % 4 == 0 else "eadc"}},
                        start_ns=T0_NS + i * 60 * 10**9, steps=20, metrics={"nrms_pct": float(i % 13)})
    return serve(recordings=folder)


def shown(page: Page) -> list[str]:
    return page.get_by_test_id("recording-row").evaluate_all("rows => rows.map(r => r.dataset.id)")


def test_the_tab_pages_sorts_and_filters_on_the_server(page: Page, server: Server):
    asked = []
    page.on("request", lambda r: asked.append(r.url) if "/api/recordings" in r.url else None)
    open_dashboard(page, server)
    page.get_by_test_id("tab-recordings").click()
    rows = page.get_by_test_id("recording-row")
    expect(rows).to_have_count(50)
    assert shown(page)[0] == "rec-119" and shown(page)[-1] == "rec-070"     # newest first
    expect(page.get_by_test_id("recordings-count")).to_have_text("120")
    expect(page.get_by_test_id("recordings-page")).to_have_text("1–50 of 120")
    assert all("limit=50" in u for u in asked), asked          # never the whole folder

    page.locator("[data-testid=recording-row][data-id='rec-100'] [data-testid=compare-select]").check()
    page.get_by_test_id("recordings-next").click()
    expect(page.get_by_test_id("recordings-page")).to_have_text("51–100 of 120")
    assert shown(page)[0] == "rec-069"
    page.locator("[data-testid=recording-row][data-id='rec-060'] [data-testid=compare-select]").check()
    expect(page.get_by_test_id("compare-open")).to_have_text("Compare selected (2)")   # across pages
    page.get_by_test_id("recordings-next").click()
    expect(rows).to_have_count(20)
    expect(page.get_by_test_id("recordings-next")).to_be_disabled()
    page.get_by_test_id("recordings-prev").click()
    expect(page.get_by_test_id("recordings-page")).to_have_text("51–100 of 120")

    page.get_by_test_id("filter-compensator").select_option("none")         # back to the first page, filtered
    expect(page.get_by_test_id("recordings-count")).to_have_text("30 of 120")
    expect(rows).to_have_count(30)
    assert all(int(i[4:]) % 4 == 0 for i in shown(page))
    page.get_by_test_id("recordings-sort").select_option("nrms_pct")
    expect(rows.first).to_have_attribute("data-id", "rec-000")
    page.get_by_test_id("filter-compensator").select_option("")
    page.get_by_test_id("filter-text").fill("rec-11")
    expect(rows).to_have_count(10)
    assert any("q=rec-11" in u for u in asked)
