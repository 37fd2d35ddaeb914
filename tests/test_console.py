"""The operator console (issue 10) in Debian's Chromium against a real
``python -m server.cli serve``: the real-time health panel, the interlock
margin bars against the recording's own peaks, the alarm log, the emergency
stop, the form following a run started over REST, the plots' pause, zoom,
cursor and window, the recordings' filters, notes and compare view, the
layout from 768 px, the offline API docs and the viewer link by the Host
the browser used.  Screenshots of the health panel, the alarm log and the
compare view go to tests/artifacts/, and to docs/ (the README's figures)
with ``EADC_UPDATE_DOCS=1``."""
from __future__ import annotations

import re
import threading
import time
import warnings

import numpy as np
import pytest
from support.browser import (Page, Server, expect, field, no_watchdog, open_dashboard,
                             shot)
from engine.recording import load

pytestmark = pytest.mark.slow   # the console in the browser, realtime runs

NO_WATCHDOG = {"max_consecutive_overruns": 0, "max_overrun_fraction": 1}


def recording(server: Server, rec_id: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load(server.recordings / f"{rec_id}.mcap")


def interlock_peaks(rec) -> dict:
    """What engine.safety checks, from every recorded step (r_{-1} = 0)."""
    r, y, F = rec.signals["r"], rec.signals["y"], rec.signals["F"]
    r_prev = np.r_[0.0, r[:-1]]
    dt = rec.config["dt"]
    peaks = {"abs_r": np.abs(r), "abs_y": np.abs(y), "abs_F": np.abs(F), "abs_error": np.abs(r_prev - y),
             "rate": np.abs(r - r_prev) / dt}
    return {k: float(v.max()) for k, v in peaks.items()}


def margin(page: Page, key: str):
    return page.get_by_test_id(f"margin-{key}")


def wait_state(page: Page, state: str, timeout: float = 30_000) -> None:
    """The run's state (created ... failed); its badge shows the verdict, which refines it."""
    expect(page.get_by_test_id("run-state")).to_have_attribute("data-state", state, timeout=timeout)


def test_health_panel_margin_bars_and_alarm_log(page: Page, server: Server):
    """sim3 in real time, its rig-error limit 1/0.9 of the run's own peak
    (known from the same run in fast mode): the health panel shows the
    overruns, lateness and watchdog; the |r - y| bar ends amber at 90 %,
    each bar's peak is the recording's own; a limit 5 % below the peak trips
    the interlock and the alarm log lists the trip, the safe state and the
    abort."""
    server.wait_until_idle()
    ref = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 2}}).json()
    peaks = interlock_peaks(recording(server, server.wait_for(ref["id"])["recording_id"]))

    open_dashboard(page, server, "sim3")
    expect(page.get_by_test_id("health-off")).to_contain_text("No run yet.")
    field(page, "duration").fill("2")
    field(page, "mode").select_option("realtime")
    no_watchdog(page)
    field(page, "rig.safety.max_error").fill(repr(peaks["abs_error"] / 0.9))
    field(page, "rig.safety.max_rate").fill(repr(peaks["rate"] / 0.5))
    page.get_by_test_id("start").click()
    wait_state(page, "running")
    panel = page.locator(".card.safety")
    expect(page.get_by_test_id("health-overruns")).to_contain_text("%", timeout=10_000)
    expect(page.get_by_test_id("health-watchdog")).to_contain_text("off")
    expect(page.get_by_test_id("health-rtt")).to_be_hidden()          # a simulated rig: no network
    expect(margin(page, "abs_r")).to_contain_text("last 1 s", timeout=10_000)
    page.wait_for_function("() => parseInt(document.querySelector('[data-testid=progress-pct]').textContent) >= 60",
                           timeout=20_000)
    shot(panel, "health-panel.png")
    wait_state(page, "completed")

    run = server.http.get(f"/api/runs/{page.get_by_test_id('run-id').get_attribute('data-run-id')}").json()
    rec = recording(server, run["recording_id"])
    got = interlock_peaks(rec)
    for key, value in got.items():
        np.testing.assert_allclose(value, peaks[key], rtol=1e-12, err_msg=key)   # paced or not, the same run
        if key == "abs_F":
            expect(margin(page, key)).to_contain_text("this rig reports no force")
            continue
        shown = float(margin(page, key).get_attribute("data-peak"))
        np.testing.assert_allclose(shown, value, rtol=1e-9, err_msg=key)          # the tap's peaks, not samples
    expect(margin(page, "abs_error")).to_have_attribute("data-state", "warn")
    assert float(margin(page, "abs_error").get_attribute("data-fraction")) == pytest.approx(0.9, abs=1e-4)
    expect(margin(page, "rate")).to_have_attribute("data-state", "ok")
    expect(margin(page, "stability_margin").locator(".margin-text")).to_have_text("–")  # no substructure: no RTHS loop
    overrun_pct = run["metrics"]["overrun_pct"]
    expect(page.get_by_test_id("health-overruns")).to_contain_text(f"{overrun_pct:.2f} %")
    expect(page.get_by_test_id("alarm-count")).to_have_text("0 alarms, 0 warnings")

    field(page, "mode").select_option("fast")
    field(page, "rig.safety.max_error").fill(repr(peaks["abs_error"] * 0.95))
    page.get_by_test_id("start").click()
    wait_state(page, "aborted")
    expect(page.get_by_test_id("run-reason")).to_contain_text("interlock: tracking error")
    items = page.get_by_test_id("alarm-item")
    expect(items.first).to_be_visible()
    kinds = [(i.get_attribute("data-kind"), i.get_attribute("data-severity")) for i in items.all()]
    assert kinds == [("abort", "alarm"), ("safe-state", "warning"), ("interlock", "alarm")], kinds   # newest first
    expect(page.get_by_test_id("alarm-count")).to_have_text("2 alarms, 1 warning")
    expect(page.get_by_test_id("alarm-log")).to_have_attribute("data-state", "alarm")
    expect(margin(page, "abs_error")).to_have_attribute("data-state", "alarm")
    shot(page.get_by_test_id("alarm-log"), "alarm-log.png")


def test_the_form_follows_a_run_started_over_rest_and_the_emergency_stop_ends_it(page: Page, server: Server):
    """Another client starts test-a (alpha 20) in real time: the page shows
    that run's config, locked, says what Stop and Emergency stop will do,
    and its Emergency stop ends the run with an alarm of its own."""
    server.wait_until_idle()
    open_dashboard(page, server, "sim3")
    other = server.http.post("/api/runs", json={"preset": "test-a", "overrides": {
        "mode": "realtime", "duration": 60, "compensator": {"alpha": 20}, **NO_WATCHDOG}})
    assert other.status_code == 201, other.text
    other_id = other.json()["id"]
    try:
        expect(page.get_by_test_id("run-id")).to_have_attribute("data-run-id", other_id, timeout=10_000)
        expect(page.get_by_test_id("preset")).to_have_value("test-a")
        expect(field(page, "compensator.alpha")).to_have_value("20")
        expect(field(page, "mode")).to_have_value("realtime")
        expect(field(page, "compensator.alpha")).to_be_disabled()
        expect(page.get_by_test_id("form-lock")).to_contain_text("started by another client")
        expect(page.get_by_test_id("start")).to_be_disabled()
        expect(page.get_by_test_id("stop")).to_be_enabled()
        explain = page.get_by_test_id("stop-explain")
        expect(explain).to_contain_text(re.compile(r"holds r = -?[\d.]+ mm for 0\.50 s, then ramps it to rest over "
                                                   r"2\.00 s: 2\.50 s in all"))
        expect(page.get_by_test_id("emergency-explain")).to_contain_text("at max_rate 10.0 m/s")
        expect(margin(page, "abs_F")).to_contain_text("kN", timeout=10_000)        # the isolator's force
        page.get_by_test_id("emergency-stop").click()
        wait_state(page, "stopped")
        # the button pressed is disabled now: the focus goes to Acknowledge (an emergency stop latches)
        expect(page.get_by_test_id("ack")).to_be_focused()
    finally:
        server.http.post(f"/api/runs/{other_id}/stop")
    expect(page.get_by_test_id("run-reason")).to_have_text("emergency stop by the operator")
    alarm = page.locator("[data-testid=alarm-item][data-kind=emergency-stop]")
    expect(alarm).to_have_attribute("data-severity", "alarm")
    expect(alarm).to_contain_text("emergency stop: ramping")
    expect(page.get_by_test_id("preset")).to_be_enabled()
    expect(page.get_by_test_id("emergency-stop")).to_be_disabled()
    done = server.http.get(f"/api/runs/{other_id}").json()
    assert done["reason"] == "emergency stop by the operator"
    assert done["metrics"]["safe_state_steps"] < 0.5 / 1e-3         # far shorter than Stop's 2.5 s


def test_a_console_opened_on_a_run_with_events_lists_each_event_once(page: Page, server: Server):
    """The page takes a run's events from GET (all of them), then from its
    stream (each socket's new ones): opened while a stopped run holds its
    command, the safe-state warning appears once, as often as the server
    has it."""
    server.wait_until_idle()
    other = server.http.post("/api/runs", json={"preset": "test-a", "overrides": {
        "mode": "realtime", "duration": 60, "rig": {"safety": {"hold_time": 20}}, **NO_WATCHDOG}})
    assert other.status_code == 201, other.text
    other_id = other.json()["id"]
    # POST stop answers once the run has ended: 20 s of hold from now
    stopper = threading.Thread(target=server.http.post, args=(f"/api/runs/{other_id}/stop",), daemon=True)
    try:
        stopper.start()
        deadline = time.monotonic() + 10
        while not any(e["kind"] == "safe-state" for e in server.http.get(f"/api/runs/{other_id}").json()["events"]):
            assert time.monotonic() < deadline, "the stop never reached the loop"
            time.sleep(0.05)
        page.goto(server.url + "/")
        expect(page.get_by_test_id("run-id")).to_have_attribute("data-run-id", other_id, timeout=10_000)
        expect(page.get_by_test_id("alarm-item")).to_have_count(1)
        page.wait_for_timeout(1000)       # a few stream statuses later: still once
        events = server.http.get(f"/api/runs/{other_id}").json()["events"]
        expect(page.get_by_test_id("alarm-item")).to_have_count(1)
        expect(page.get_by_test_id("alarm-count")).to_have_text("0 alarms, 1 warning")
        expect(page.locator("#events-count")).to_have_text(str(len(events)))
    finally:
        server.http.post(f"/api/runs/{other_id}/emergency-stop")
        stopper.join(timeout=30)
        server.wait_until_idle()


def plots_data(page: Page) -> tuple[int, float, float]:
    plots = page.get_by_test_id("plots")
    t0, t1 = map(float, plots.get_attribute("data-range").split(","))
    return int(plots.get_attribute("data-points") or 0), t0, t1


def test_plots_pause_zoom_cursor_window_and_the_whole_run(page: Page, server: Server):
    server.wait_until_idle()
    open_dashboard(page, server, "sim3")
    field(page, "duration").fill("6")
    field(page, "mode").select_option("realtime")
    no_watchdog(page)
    page.get_by_test_id("start").click()
    wait_state(page, "running")
    page.wait_for_function("() => Number(document.querySelector('[data-testid=plots]').dataset.points) > 300",
                           timeout=20_000)

    page.get_by_test_id("plot-pause").click()
    expect(page.get_by_test_id("plots")).to_have_attribute("data-state", "paused")
    frozen = plots_data(page)
    progress = page.get_by_test_id("progress-pct").inner_text()
    page.wait_for_timeout(1000)
    assert plots_data(page) == frozen, "the plots moved while paused"
    assert page.get_by_test_id("progress-pct").inner_text() != progress, "the run stopped with the plots"
    page.get_by_test_id("plot-pause").click()
    expect(page.get_by_test_id("plots")).to_have_attribute("data-state", "live")
    page.wait_for_function(f"() => Number(document.querySelector('[data-testid=plots]').dataset.points) > {frozen[0]}")

    # cursor readout: the k_hat legend reads the value under the pointer
    over = page.locator("#plot-k .u-over")
    over.evaluate("e => e.scrollIntoView({block: 'center'})")     # clear of the sticky station bar
    box = over.bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.8, box["y"] + box["height"] / 2)
    value = page.locator("#plot-k .u-legend .u-series").nth(1).locator(".u-value")
    expect(value).not_to_have_text("–")
    assert 0.9 < float(value.inner_text()) < 1.05
    # zoom: drag across a third of the plot; every plot gets that range, the view stops following
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] / 2, steps=5)
    page.mouse.up()
    expect(page.get_by_test_id("plots")).to_have_attribute("data-state", "zoomed")
    _, z0, z1 = plots_data(page)
    expect(page.get_by_test_id("plot-live")).to_be_visible()
    page.wait_for_timeout(600)
    assert plots_data(page)[1:] == (z0, z1), "a zoomed view kept following the run"
    over.dblclick()
    expect(page.get_by_test_id("plots")).to_have_attribute("data-state", "live")

    page.get_by_test_id("plot-window").select_option("5")
    wait_state(page, "completed")
    # the plots redraw a moment after the last samples
    page.wait_for_function("() => document.querySelector('[data-testid=plots]').dataset.points === '3000'")
    _, t0, t1 = plots_data(page)
    assert t1 - t0 == pytest.approx(5.0) and t1 == pytest.approx(6.0, abs=0.01)
    page.get_by_test_id("plot-window").select_option("all")
    points, t0, t1 = plots_data(page)
    assert t0 == 0 and points == 3000, (points, t0)          # the whole run at 500 points a simulated second


def test_recordings_columns_filters_notes_and_compare(page: Page, server: Server):
    server.wait_until_idle()
    ids = {}
    for name, overrides in (("eadc", {}), ("none", {"compensator": {"kind": "none"}}),
                            ("rt", {"mode": "realtime", "duration": 0.5, **NO_WATCHDOG})):
        r = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 1, **overrides}}).json()
        ids[name] = server.wait_for(r["id"])["recording_id"]
    open_dashboard(page, server, "sim3")
    page.get_by_test_id("tab-recordings").click()
    row = {k: page.locator(f"[data-testid=recording-row][data-id='{v}']") for k, v in ids.items()}
    expect(row["none"].get_by_test_id("recording-compensator")).to_have_text("none")
    expect(row["eadc"].get_by_test_id("recording-compensator")).to_have_text("eadc α 10")
    expect(row["rt"].get_by_test_id("recording-mode")).to_have_text("realtime")

    page.get_by_test_id("filter-compensator").select_option("none")
    expect(row["none"]).to_be_visible()
    expect(row["eadc"]).to_have_count(0)
    page.get_by_test_id("filter-compensator").select_option("")
    page.get_by_test_id("filter-mode").select_option("realtime")
    expect(row["rt"]).to_be_visible()
    expect(row["none"]).to_have_count(0)
    page.get_by_test_id("filter-mode").select_option("")
    page.get_by_test_id("filter-text").fill(ids["eadc"])
    expect(page.get_by_test_id("recording-row")).to_have_count(1)
    page.get_by_test_id("filter-text").fill("")

    row["eadc"].get_by_test_id("row-menu").click()
    row["eadc"].get_by_test_id("notes-open").click()
    expect(page.get_by_test_id("notes-status")).to_have_text("no notes yet")
    page.get_by_test_id("notes-text").fill("alpha 10 baseline; specimen B")
    page.get_by_test_id("notes-save").click()
    expect(row["eadc"].get_by_test_id("recording-notes")).to_have_text("alpha 10 baseline; specimen B")
    assert (server.recordings / f"{ids['eadc']}.notes.json").is_file()
    page.get_by_test_id("filter-text").fill("specimen b")        # notes are searched too
    expect(page.get_by_test_id("recording-row")).to_have_count(1)
    page.get_by_test_id("filter-text").fill("")

    expect(page.get_by_test_id("compare-open")).to_be_disabled()
    row["eadc"].get_by_test_id("compare-select").check()
    row["none"].get_by_test_id("compare-select").check()
    page.get_by_test_id("compare-open").click()
    compare = page.get_by_test_id("compare")
    expect(compare.get_by_test_id("compare-row")).to_have_count(2)
    for name in ("eadc", "none"):
        m = server.http.get(f"/api/recordings/{ids[name]}").json()["metrics"]
        cmp_row = compare.locator(f"[data-testid=compare-row][data-id='{ids[name]}']")
        expect(cmp_row.get_by_test_id("compare-j1")).to_have_text(f"{m['delay_ms']:.2f}")
        expect(cmp_row.get_by_test_id("compare-j2")).to_have_text(f"{m['nrms_pct']:.2f}")
        expect(cmp_row.get_by_test_id("compare-j3")).to_have_text(f"{m['peak_pct']:.2f}")
    for plot in ("compare-tau", "compare-error"):
        expect(page.get_by_test_id(plot)).to_have_attribute("data-series", "2")
        assert int(page.get_by_test_id(plot).get_attribute("data-points")) <= 1200
    shot(compare, "compare.png")

    # a recording still being written offers none of its actions
    live = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {
        "mode": "realtime", "duration": 60, **NO_WATCHDOG}}).json()
    try:
        page.get_by_role("button", name="Refresh").click()
        writing = page.locator(f"[data-testid=recording-row][data-id='{live['recording_id']}']")
        expect(writing).to_have_attribute("data-state", "running")
        expect(writing.get_by_test_id("download")).to_have_attribute("aria-disabled", "true")
        assert writing.get_by_test_id("download").get_attribute("href") is None
        for action in ("replay", "report-open", "delete", "compare-select"):
            expect(writing.get_by_test_id(action)).to_be_disabled()
    finally:
        server.http.post(f"/api/runs/{live['id']}/stop")


@pytest.mark.parametrize("width", [768, 1024, 1920])
def test_the_layout_fits_from_768_px_to_wide_screens(browser, server: Server, width):  # noqa: F811
    server.wait_until_idle()
    if not server.recordings_ids():
        server.wait_for(server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}})
                        .json()["id"])
    context = browser.new_context(viewport={"width": width, "height": 900})
    try:
        pg = context.new_page()
        open_dashboard(pg, server, "case1")
        for tab in ("test", "recordings", "campaigns"):
            pg.get_by_test_id(f"tab-{tab}").click()
            overflow = pg.evaluate("document.scrollingElement.scrollWidth")
            assert overflow <= width, f"{tab} tab at {width} px: the page is {overflow} px wide"
    finally:
        context.close()


def test_api_docs_and_redoc_work_with_no_internet(browser, server: Server):  # noqa: F811
    """Every request to another host is blocked: /docs lists every
    operation, /redoc renders them, and neither tried to reach the internet."""
    context = browser.new_context()
    outside: list[str] = []

    def gate(route):
        url = route.request.url
        if url.startswith(server.url):
            route.continue_()
        else:
            outside.append(url)
            route.abort()
    context.route("**/*", gate)
    try:
        spec = server.http.get("/openapi.json").json()
        operations = {(method.upper(), path) for path, ops in spec["paths"].items() for method in ops}
        pg = context.new_page()
        pg.goto(server.url + "/docs")
        expect(pg.locator(".opblock-summary-path", has_text="/api/runs/{run_id}/emergency-stop")).to_be_visible(
            timeout=15_000)
        listed = {(b.locator(".opblock-summary-method").inner_text(), b.locator(".opblock-summary-path").inner_text())
                  for b in pg.locator(".opblock").all()}
        assert listed == operations
        pg.goto(server.url + "/redoc")
        expect(pg.get_by_text("Emergency Stop Run").first).to_be_attached(timeout=15_000)
        expect(pg.get_by_text("Get Recording Signals").first).to_be_attached()
    finally:
        context.close()
    assert outside == [], f"the docs tried to reach the internet: {outside}"

