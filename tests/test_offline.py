"""No request leaves the machine (issue 17): in Debian's Chromium, with every
request to another host blocked and recorded, the console, the API docs and
the Rerun web viewer its link opens (on a live run) ask nothing of the
internet, and the viewer follows the live run without a click, by the name
the browser used for the server.

What the viewer's program still tries (its analytics, which rerun 0.41 cannot
turn off) the page's Content-Security-Policy refuses inside the browser, before
any request is made (server/rerun_web.py); such a refusal is never a request,
and the route below sees every request that is one."""
from __future__ import annotations

import time
from urllib.parse import urlsplit

import pytest

from support.browser import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, Page, Server, expect, field, no_watchdog, open_dashboard
from support.serving import free_port
from support.viewer_page import wait_for_tau_hat

LIVE_TIMEOUT_S = 240.0    # the wasm start and the first data on a loaded 2-core machine (see the report)

LOCAL = frozenset({"127.0.0.1", "localhost", "::1"})


@pytest.fixture(scope="module")
def server(serve):
    return serve(viewer=True)


def block_outside(context, local=LOCAL) -> list[str]:
    """Route every request of ``context``: those to a host of ``local`` go
    on, any other is aborted and recorded in the returned list."""
    outside: list[str] = []

    def gate(route):
        url = route.request.url
        if url.startswith(("data:", "blob:")) or urlsplit(url).hostname in local:
            route.continue_()
        else:
            outside.append(f"{route.request.resource_type} {url}")
            route.abort()
    context.route("**/*", gate)
    return outside


def test_the_console_and_the_api_docs_ask_nothing_of_the_internet(browser, server: Server):
    context = browser.new_context(viewport={"width": 1440, "height": 900})
    outside = block_outside(context)
    try:
        pg = context.new_page()
        open_dashboard(pg, server, "sim3")
        expect(pg.get_by_test_id("viewer-link")).to_have_text("Open Rerun viewer ↗")
        for tab in ("recordings", "campaigns", "test"):
            pg.get_by_test_id(f"tab-{tab}").click()
        pg.goto(server.url + "/docs")
        expect(pg.locator(".opblock").first).to_be_visible(timeout=15_000)
        pg.goto(server.url + "/redoc")
        expect(pg.get_by_text("Emergency Stop Run").first).to_be_attached(timeout=15_000)
    finally:
        context.close()
    assert outside == [], f"the console or the docs tried to reach the internet: {outside}"


def said_line(page: Page, said: list[str], prefix: str, start: int) -> int:
    """The index of the first line of ``said`` from ``start`` on that begins
    with ``prefix``, waiting up to LIVE_TIMEOUT_S for it (playwright hands
    the page's console lines over while it waits)."""
    deadline = time.monotonic() + LIVE_TIMEOUT_S
    while True:
        found = [i for i, m in enumerate(said[start:], start) if m.startswith(prefix)]
        if found:
            return found[0]
        if time.monotonic() > deadline:
            viewer_said = [m for m in said if m.startswith("eadc:")]
            pytest.fail(f"the viewer did not say {prefix!r} in {LIVE_TIMEOUT_S:g} s; it said {viewer_said[-20:]}")
        page.wait_for_timeout(250)


@pytest.mark.slow
def test_the_viewer_link_opens_on_the_live_run_by_the_browsers_name_and_asks_nothing_of_the_internet(
        browser, tmp_path):
    """The console's viewer link, opened while a realtime run is live, on a
    server that answers to lab-console.test (--allowed-host), which this
    browser resolves to 127.0.0.1: the link and the gRPC address inside it
    carry that name, not 127.0.0.1; the viewer's page starts, opens the
    run's recording, selects its timeline t, moves its time cursor with the
    data and draws tau_hat, with no click in it and while the run is still
    running; no request of the page or its program leaves the machine.

    One viewer for all of it: the viewer's program is the suite's heaviest
    page (software rendering), and each check needs the same page."""
    name = "lab-console.test"
    grpc = free_port()
    server = Server(tmp_path / "recordings", "--allowed-host", name, "--grpc-port", str(grpc),
                    "--web-port", str(free_port()), viewer=True)
    run_id = None
    said: list[str] = []
    b = browser.browser_type.launch(executable_path=str(CHROMIUM),
                                    args=[*CHROMIUM_ARGS, f"--host-resolver-rules=MAP {name} 127.0.0.1"])
    try:
        health = server.http.get("/api/health", headers={"Host": f"{name}:{server.port}"}).json()
        assert health["viewer"]["web_url"] == (f"http://{name}:{server.port}/viewer/?url=rerun%2Bhttp%3A%2F%2F"
                                               f"{name}%3A{grpc}%2Fproxy")
        assert health["viewer"]["grpc_url"] == f"rerun+http://{name}:{grpc}/proxy"
        assert server.http.get("/api/health").json()["viewer"]["web_url"].startswith(
            f"http://127.0.0.1:{server.port}/viewer/")
        context = b.new_context(viewport={"width": 1440, "height": 900})
        outside = block_outside(context, LOCAL | {name})
        try:
            pg = context.new_page()
            pg.goto(f"http://{name}:{server.port}/")
            pg.wait_for_selector("body[data-ready=true]", timeout=15_000)
            link = pg.get_by_test_id("viewer-link")
            expect(link).to_have_text("Open Rerun viewer ↗")
            assert link.get_attribute("href") == health["viewer"]["web_url"]
            pg.select_option("[data-testid=preset]", "sim3")
            field(pg, "duration").fill("600")            # live for the whole test; stopped at its end
            field(pg, "mode").select_option("realtime")
            no_watchdog(pg)
            pg.get_by_test_id("start").click()
            expect(pg.get_by_test_id("run-state")).to_have_attribute("data-state", "running", timeout=30_000)
            run_id = server.http.get("/api/health").json()["active_run"]
            # every console line of the viewer's page from its first: a line said before
            # a wait began is not missed
            context.on("page", lambda p: p.on("console", lambda m: said.append(m.text)))
            with context.expect_page() as opened:
                link.click()
            viewer: Page = opened.value
            assert viewer.url.startswith(f"http://{name}:{server.port}/viewer/")
            # the viewer's program busies the page's main thread, which then answers no DOM
            # query and few screenshots: wait on what the viewer says (server/rerun_web.py)
            # first the timeline t (the viewer may show another, such as log_time, for a
            # moment before the run's blueprint selects t), then its cursor moving on it
            on_t = f"eadc: viewer timeline_change recording={run_id} timeline=t "
            following = f"eadc: viewer time_update recording={run_id} "
            after = said_line(viewer, said, on_t, 0)
            said_line(viewer, said, following, after + 1)
            on_run = [m for m in said if m.startswith("eadc: viewer") and f"recording={run_id}" in m]
            assert any(m.startswith("eadc: viewer recording_open") for m in on_run), on_run
            viewer.set_viewport_size({"width": 1600, "height": 1000})
            wait_for_tau_hat(viewer, ARTIFACTS / "console_viewer.png")
            assert server.http.get(f"/api/runs/{run_id}").json()["state"] == "running", \
                "the run ended before the viewer followed it: not a live view"
        finally:
            context.close()
            # first, even when the viewer never followed the run: what left (or tried to) is the worse fault
            assert outside == [], f"the viewer tried to reach the internet: {outside}"
    finally:
        b.close()
        if run_id:
            server.http.post(f"/api/runs/{run_id}/stop")
            server.wait_for(run_id)
        server.close()
    refused = [m for m in said if "Content Security Policy" in m]
    print(f"the page's CSP refused {len(refused)} attempts of the viewer's program (its analytics)")
