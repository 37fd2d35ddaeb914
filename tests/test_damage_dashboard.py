"""A damaged recording on the dashboard, in Debian's Chromium against a real
server: the recordings table shows it ``damaged`` with what it lost, and
the compare view overlays its readable steps saying which are lost."""
from __future__ import annotations

from support.browser import Page, Server, expect, open_dashboard
from mcap.reader import make_reader


def _damage_a_middle_chunk(path) -> None:
    with path.open("rb") as f:
        chunks = sorted((c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)
    assert len(chunks) >= 3
    offset, length = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[offset + length // 2:offset + length // 2 + 4096] = bytes(4096)
    path.write_bytes(bytes(data))


def test_a_damaged_recording_is_shown_damaged_and_compared_with_a_warning(page: Page, server: Server):  # noqa: F811
    server.wait_until_idle()
    r = server.http.post("/api/runs", json={"preset": "case1"}).json()      # 100,000 steps: several chunks
    rec_id = server.wait_for(r["id"])["recording_id"]
    _damage_a_middle_chunk(server.recordings / f"{rec_id}.mcap")
    r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 1}}).json()
    intact = server.wait_for(r["id"])["recording_id"]
    listed = {x["id"]: x for x in server.http.get("/api/recordings").json()}[rec_id]
    assert listed["state"] == "damaged"

    open_dashboard(page, server, "sim3")
    page.get_by_test_id("tab-recordings").click()
    row = page.locator(f"[data-testid=recording-row][data-id='{rec_id}']")
    expect(row).to_have_attribute("data-state", "damaged")
    expect(row.get_by_test_id("recording-state")).to_have_text("damaged")
    assert "are lost" in row.get_by_test_id("recording-state").locator("..").get_attribute("title")

    row.get_by_test_id("compare-select").check()
    page.locator(f"[data-testid=recording-row][data-id='{intact}']").get_by_test_id("compare-select").check()
    page.get_by_test_id("compare-open").click()
    expect(page.get_by_test_id("compare").get_by_test_id("compare-row")).to_have_count(2)
    expect(page.locator("#compare-status")).to_contain_text(f"steps {listed['first_bad_step']}-")
    expect(page.locator("#compare-status")).to_contain_text("are lost")
    expect(page.get_by_test_id("compare-tau")).to_have_attribute("data-series", "2")
