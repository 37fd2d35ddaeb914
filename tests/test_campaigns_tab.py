"""The console's Campaigns tab (issue 11, item 2) in Debian's Chromium
against a real ``python -m server.cli serve`` with a token and a campaigns
folder: a campaign written in the form, refused without the token, started
with it, run on the server's Dask cluster to completed, its report's
table and figures on the page and its files downloadable; a bad key
refused beside the form with the key named; a live realtime run refusing
a campaign (409); the sample-count preview and the spec's TOML and JSON
text against the engine's own planner; a report's text never taken as
HTML.  A screenshot of the tab goes to tests/artifacts/, and to docs/ with
``EADC_UPDATE_DOCS=1``."""
from __future__ import annotations

import json
import math
import os
import shutil
import tomllib

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support.browser import ARTIFACTS, Page, Server, expect
from engine.campaign.spec import parse_spec, plan
from engine.campaign.store import METADATA_KEY
from support.serving import REPO

pytestmark = pytest.mark.slow   # campaigns in the browser

TOKEN = "campaign-secret"
GRID = [("compensator.alpha", "10, 20"), ("estimator.discretisation", "forward, exact")]
SET = "duration = 0.5\nmetrics_start = 0.0"


@pytest.fixture(scope="module")
def server(serve, tmp_path_factory):
    root = tmp_path_factory.mktemp("campaigns-tab")
    srv = serve("--campaigns", str(root / "campaigns"), "--campaign-workers", "1", "--token", TOKEN,
                recordings=root / "recordings")
    srv.campaigns = root / "campaigns"
    srv.auth = {"Authorization": f"Bearer {TOKEN}"}
    return srv


def open_tab(page: Page, server: Server, token: bool = True) -> None:
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready=true]", timeout=15_000)
    if token:
        set_token(page)
    page.get_by_test_id("tab-campaigns").click()
    expect(page.get_by_test_id("camp-preset")).to_have_value("sim3")


def set_token(page: Page) -> None:
    page.locator("#token").fill(TOKEN)
    page.locator("#token-save").click()


def fill_spec(page: Page, *, preset="sim3", repeats=1, workers="1", set_lines=SET, grid=GRID, random=None):
    """The form as an operator fills it; ``random``: (n, seed, [(key, dist, lo, hi)])."""
    page.get_by_test_id("camp-preset").select_option(preset)
    page.get_by_test_id("camp-repeats").fill(str(repeats))
    page.get_by_test_id("camp-workers").fill(workers)
    page.get_by_test_id("camp-set").fill(set_lines)
    rows = page.get_by_test_id("camp-grid-row")
    for i, (key, values) in enumerate(grid):
        if i >= rows.count():
            page.get_by_test_id("camp-add-grid").click()
        rows.nth(i).get_by_test_id("camp-grid-key").fill(key)
        rows.nth(i).get_by_test_id("camp-grid-values").fill(values)
    if random:
        n, seed, keys = random
        for key, dist, lo, hi in keys:
            page.get_by_test_id("camp-add-random").click()
            row = page.get_by_test_id("camp-random-row").last
            row.get_by_test_id("camp-random-key").fill(key)
            row.get_by_test_id("camp-random-dist").select_option(dist)
            row.get_by_test_id("camp-random-lo").fill(lo)
            row.get_by_test_id("camp-random-hi").fill(hi)
        page.get_by_test_id("camp-random-n").fill(str(n))
        page.get_by_test_id("camp-random-seed").fill(str(seed))


def spec_texts(page: Page) -> tuple[dict, dict]:
    """The spec as the page shows it: the TOML (parsed) and the JSON body."""
    fmt = page.get_by_test_id("camp-text-format")
    fmt.select_option("toml")
    toml = tomllib.loads(page.get_by_test_id("camp-spec-text").inner_text())
    fmt.select_option("json")
    body = json.loads(page.get_by_test_id("camp-spec-text").inner_text())
    fmt.select_option("toml")
    return toml, body


def shown_count(page: Page) -> int:
    return int(page.get_by_test_id("camp-sample-count").get_attribute("data-samples"))


def campaign_ids(server: Server) -> set[str]:
    return {c["id"] for c in server.http.get("/api/campaigns").json()}


def shot(locator, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    locator.screenshot(path=str(ARTIFACTS / name))
    if os.environ.get("EADC_UPDATE_DOCS") == "1":
        (REPO / "docs" / name).write_bytes((ARTIFACTS / name).read_bytes())


def test_a_campaign_launched_from_the_tab_completes_and_shows_its_report(page: Page, server: Server):
    """sim3, 0.5 s, alpha [10, 20] x discretisation [forward, exact], 1
    repeat, 1 worker: 4 samples.  Without the token the start is a 401
    said beside the form (nothing starts); with it the campaign runs to
    completed, 4 of 4, the progress climbing; the report's points table
    holds the results file's J2 of each point, its figures load, and the
    download links answer with the results and the report."""
    open_tab(page, server, token=False)
    fill_spec(page)
    expect(page.get_by_test_id("camp-sample-count")).to_have_text("4")
    before = campaign_ids(server)

    page.get_by_test_id("camp-start").click()
    refusal = page.get_by_test_id("camp-refusal")
    expect(refusal).to_have_attribute("data-status", "401")
    expect(refusal).to_contain_text("API token")
    expect(page.get_by_test_id("token-box")).to_be_visible()
    assert campaign_ids(server) == before, "a refused campaign started"

    set_token(page)
    page.evaluate("""() => {
        window.seenDone = [];
        const bar = document.querySelector('[data-testid=camp-progress]');
        new MutationObserver(() => window.seenDone.push(Number(bar.dataset.done)))
            .observe(bar, {attributes: true, attributeFilter: ['data-done']});
    }""")
    toml, body = spec_texts(page)
    page.get_by_test_id("camp-start").click()
    expect(refusal).to_be_hidden()
    expect(page.get_by_test_id("camp-state")).to_have_text("completed", timeout=180_000)
    cid = page.get_by_test_id("camp-live").get_attribute("data-campaign-id")
    assert cid and cid not in before

    status = server.http.get(f"/api/campaigns/{cid}").json()
    assert status["summary"]["samples"] == 4 and status["summary"]["failed"] == 0, status
    assert status["spec"]["grid"] == body["spec"]["grid"] == toml["grid"]
    expect(page.get_by_test_id("camp-progress-text")).to_have_text("4 / 4")
    expect(page.get_by_test_id("camp-progress")).to_have_attribute("aria-valuenow", "100")
    expect(page.get_by_test_id("camp-counts")).to_contain_text("4 of 4 samples done, 0 failed")
    seen = page.evaluate("window.seenDone")
    assert seen == sorted(seen) and seen[-1] == 4, f"the progress went backwards or stopped short: {seen}"
    expect(page.get_by_test_id("camp-stop")).to_be_disabled()

    # the points table against the results file: each point's J2
    report = page.get_by_test_id("camp-report-body")
    expect(report.locator("h2")).to_have_text("Campaign report", timeout=60_000)
    table = report.locator("table").filter(has=page.locator("th", has_text="J2 median"))
    headers = table.locator("th").all_inner_texts()
    assert headers[:2] == ["compensator.alpha", "estimator.discretisation"], headers
    rows = [r.locator("td").all_inner_texts() for r in table.locator("tbody tr").all()]
    assert len(rows) == 4, rows
    results = pq.read_table(server.campaigns / cid / "results.parquet").to_pylist()
    j2 = {(float(r["compensator.alpha"]), r["estimator.discretisation"]): r["nrms_pct"] for r in results}
    col = headers.index("J2 median")
    shown = {(float(r[0]), r[1]): float(r[col]) for r in rows}
    assert shown.keys() == j2.keys()
    for point, value in j2.items():
        assert math.isclose(shown[point], value, rel_tol=5e-3), (point, shown[point], value)

    figures = server.http.get(f"/api/campaigns/{cid}/report").json()["figures"]
    images = report.locator("img")
    expect(images).to_have_count(len(figures))
    assert figures, "the report has no figure"
    page.wait_for_function("""() => [...document.querySelectorAll('[data-testid=camp-report-body] img')]
        .every(i => i.complete && i.naturalWidth > 100)""", timeout=30_000)
    assert sorted(images.evaluate_all("els => els.map(e => e.dataset.figure)")) == sorted(figures)

    parquet = server.http.get(page.get_by_test_id("camp-download-results").get_attribute("href"))
    assert parquet.status_code == 200 and parquet.content[:4] == b"PAR1"
    md = server.http.get(page.get_by_test_id("camp-download-report").get_attribute("href"))
    assert md.status_code == 200 and md.text.startswith("# Campaign report")
    assert f"POST /api/campaigns ({cid})" in md.text

    row = page.locator(f"[data-testid=camp-list-row][data-id='{cid}']")
    expect(row).to_have_attribute("data-state", "completed")
    expect(row).to_contain_text("4 / 4")
    page.set_viewport_size({"width": 1440, "height": 1400})
    shot(page.locator("[data-tab-panel=campaigns]"), "campaigns.png")


def test_a_campaign_is_followed_after_a_reload_and_stopped_with_its_samples_kept(page: Page, server: Server):
    """1000 samples: the progress climbs; a reload of the page follows the
    running campaign again; Start is disabled while it runs; Stop ends it
    stopped, with fewer samples than planned, and the report counts the
    samples that ran."""
    open_tab(page, server)
    fill_spec(page, repeats=250)
    expect(page.get_by_test_id("camp-sample-count")).to_have_text("1,000")
    page.get_by_test_id("camp-start").click()
    expect(page.get_by_test_id("camp-state")).to_have_text("running", timeout=30_000)
    cid = page.get_by_test_id("camp-live").get_attribute("data-campaign-id")
    page.wait_for_function("() => Number(document.querySelector('[data-testid=camp-progress]').dataset.done) > 0",
                           timeout=60_000)
    page.reload()
    page.wait_for_selector("body[data-ready=true]", timeout=15_000)
    page.get_by_test_id("tab-campaigns").click()
    expect(page.get_by_test_id("camp-live")).to_have_attribute("data-campaign-id", cid)
    expect(page.get_by_test_id("camp-state")).to_have_text("running")
    expect(page.get_by_test_id("camp-start")).to_be_disabled()
    bar = page.get_by_test_id("camp-progress")
    assert bar.get_attribute("data-total") == "1000"
    page.get_by_test_id("camp-stop").click()
    expect(page.get_by_test_id("camp-state")).to_have_text("stopped", timeout=60_000)
    expect(page.get_by_test_id("camp-reason")).to_contain_text("stopped by the operator")
    done = int(bar.get_attribute("data-done"))
    assert 0 < done < 1000, done
    status = server.http.get(f"/api/campaigns/{cid}").json()
    assert status["state"] == "stopped" and status["done"] == done
    rows = pq.read_table(server.campaigns / cid / "results.parquet").num_rows
    assert rows == done
    expect(page.get_by_test_id("camp-report-body").locator("p").first).to_contain_text(f"{done} samples at",
                                                                                        timeout=60_000)
    expect(page.get_by_test_id("camp-start")).to_be_enabled()


def test_a_bad_key_is_refused_beside_the_form_naming_the_key(page: Page, server: Server):
    """An alpha of 0.5 in the grid, then a misspelled [set] key: each is a
    422 shown beside the form with the key it names, that key's row marked;
    no campaign is created."""
    open_tab(page, server)
    before = campaign_ids(server)
    fill_spec(page, grid=[("compensator.alpha", "0.5, 20")])
    page.get_by_test_id("camp-start").click()
    refusal = page.get_by_test_id("camp-refusal")
    expect(refusal).to_have_attribute("data-status", "422")
    expect(refusal.get_by_test_id("camp-refusal-key")).to_have_text("compensator.alpha")
    expect(refusal).to_contain_text("1 < compensator.alpha")
    row = page.get_by_test_id("camp-grid-row").first
    expect(row).to_have_class("spec-row grid-row invalid")
    expect(row.get_by_test_id("camp-row-error")).to_contain_text("compensator.alpha = 0.5")

    fill_spec(page, set_lines=SET + "\ncompensator.alfa = 10", grid=[("compensator.alpha", "10, 20")])
    page.get_by_test_id("camp-start").click()
    expect(refusal.get_by_test_id("camp-refusal-key")).to_have_text("compensator.alfa")
    expect(refusal).to_contain_text("unknown key")
    expect(page.get_by_test_id("camp-set-error")).to_contain_text("compensator.alfa")
    assert campaign_ids(server) == before, "a refused campaign left a folder"


def test_a_live_realtime_run_refuses_the_campaign_with_409(page: Page, server: Server):
    open_tab(page, server)
    fill_spec(page)
    run = server.http.post("/api/runs", headers=server.auth, json={"preset": "sim3", "overrides": {
        "mode": "realtime", "duration": 30, "max_consecutive_overruns": 0, "max_overrun_fraction": 1}})
    assert run.status_code == 201, run.text
    try:
        page.get_by_test_id("camp-start").click()
        refusal = page.get_by_test_id("camp-refusal")
        expect(refusal).to_have_attribute("data-status", "409")
        expect(refusal).to_contain_text("a realtime run is live")
    finally:
        server.http.post(f"/api/runs/{run.json()['id']}/stop", headers=server.auth)
    expect(page.get_by_test_id("camp-state")).to_have_text("idle")


@pytest.mark.parametrize("form", [
    dict(grid=GRID),
    dict(repeats=3, grid=[("preset", "sim1, sim3"), ("estimator.Q_scale", "0.01, 1, 100")]),
    dict(repeats=2, grid=[("compensator.alpha", "10, 20")],
         random=(3, 7, [("estimator.R", "log_uniform", "1e-12", "1e-8"), ("rig.tau", "uniform", "0.01", "0.05")])),
    dict(grid=[("estimator.P0", "[1e-6, 1e-4, 1e-2], [1e-6, 1e-3, 1e-1]")], set_lines="duration = 1"),
    dict(grid=[], random=(5, 1, [("rig.k", "uniform", "0.9", "1.1")])),
], ids=["grid", "preset-grid-and-scale", "grid-times-random", "tuple-lists", "random-only"])
def test_the_sample_count_and_the_spec_text_are_the_engines(page: Page, server: Server, form):
    """The count the page previews is the number of samples
    engine.campaign.spec.plan makes of the TOML the page shows; the TOML
    and the JSON body are the same spec."""
    open_tab(page, server)
    fill_spec(page, **form)
    toml, body = spec_texts(page)
    assert toml == body["spec"]
    assert body.get("workers") == 1
    expected = len(plan(parse_spec(toml)))
    assert shown_count(page) == expected
    expect(page.get_by_test_id("camp-start")).to_be_enabled()


def test_a_campaign_rehearsed_on_a_recording_of_the_server(page: Page, server: Server):
    """A test-c recording of this server offered to rehearse on: the JSON
    names it by id (the API's rule), the TOML by its path (the command
    line's), and the campaign runs on the rig identified from it."""
    run = server.http.post("/api/runs", headers=server.auth,
                           json={"preset": "test-c", "overrides": {"duration": 3}}).json()
    rec_id = server.wait_for(run["id"])["recording_id"]
    open_tab(page, server)
    fill_spec(page, grid=[("compensator.alpha", "10, 20")])
    expect(page.locator(f"#camp-rehearse option[value='{rec_id}']")).to_contain_text("test-c")
    page.get_by_test_id("camp-rehearse").select_option(rec_id)
    toml, body = spec_texts(page)
    assert body["spec"]["rehearse"] == rec_id
    assert toml["rehearse"] == str(server.recordings.resolve() / f"{rec_id}.mcap")
    assert len(plan(parse_spec(toml))) == shown_count(page) == 2
    page.get_by_test_id("camp-start").click()
    expect(page.get_by_test_id("camp-state")).to_have_text("completed", timeout=180_000)
    cid = page.get_by_test_id("camp-live").get_attribute("data-campaign-id")
    identified = json.loads((server.campaigns / cid / "identified.json").read_text())
    assert identified["recording"].endswith(f"{rec_id}.mcap")
    expect(page.get_by_test_id("camp-counts")).to_contain_text("2 of 2 samples done, 0 failed")


def test_a_form_that_is_not_a_spec_says_where_and_cannot_start(page: Page, server: Server):
    open_tab(page, server)
    fill_spec(page, grid=[("compensator.alpha", "10 20")], set_lines="duration 0.5")
    row = page.get_by_test_id("camp-grid-row").first
    expect(row.get_by_test_id("camp-row-error")).to_contain_text("10 20 is not a value")
    expect(page.get_by_test_id("camp-set-error")).to_contain_text("[set] line 1")
    expect(page.get_by_test_id("camp-sample-count")).to_have_text("–")
    expect(page.get_by_test_id("camp-start")).to_be_disabled()
    row.get_by_test_id("camp-grid-values").fill("10, 20")
    page.get_by_test_id("camp-set").fill("duration = 0.5")
    expect(page.get_by_test_id("camp-sample-count")).to_have_text("2")
    expect(page.get_by_test_id("camp-start")).to_be_enabled()


def write_finished_campaign(folder, text: str = "sim3") -> None:
    """A finished campaign's folder (four samples of docs/campaigns/qr),
    its spec and its preset column set to ``text``."""
    table = pq.read_table(REPO / "docs" / "campaigns" / "qr" / "results.parquet")
    every = table.to_pylist()
    first_seed = min(r["seed"] for r in every)
    rows = [r for r in every if r["preset"] == "sim3" and r["estimator.Q_scale"] in (1.0, 100.0)
            and r["estimator.R"] in (1e-10, 1e-8) and r["seed"] == first_seed]
    assert len(rows) == 4
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    meta["spec"] = text
    small = pa.Table.from_pylist([{**r, "preset": text} for r in rows], schema=table.schema)
    small = small.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})
    folder.mkdir(parents=True)
    pq.write_table(small, folder / "results.parquet")


HOSTILE = '<img src=x onerror="window.__xss = 1"><b id="injected">bold</b>'


def test_a_report_is_text_never_html(page: Page, server: Server):
    """A campaign of an earlier server (a folder with a results file) whose
    spec path and a key's value hold HTML: listed, its report opens, and
    that HTML is shown as text; the only images are the report's figures."""
    cid = "20200101-000000-hostile-0000"
    folder = server.campaigns / cid
    try:
        write_finished_campaign(folder, text=HOSTILE)
        open_tab(page, server)
        row = page.locator(f"[data-testid=camp-list-row][data-id='{cid}']")
        expect(row).to_have_attribute("data-state", "completed")
        row.get_by_test_id("camp-open").click()
        report = page.get_by_test_id("camp-report-body")
        expect(report.locator("h2")).to_have_text("Campaign report", timeout=60_000)
        expect(report.locator("code", has_text=HOSTILE).first).to_be_visible()
        expect(report.locator("td", has_text=HOSTILE).first).to_be_attached()
        expect(page.locator("#injected")).to_have_count(0)
        figures = server.http.get(f"/api/campaigns/{cid}/report").json()["figures"]
        srcs = report.locator("img").evaluate_all("els => els.map(e => e.getAttribute('src'))")
        assert sorted(srcs) == sorted(f"/api/campaigns/{cid}/files/{name}" for name in figures)
        assert page.evaluate("window.__xss") is None
    finally:
        shutil.rmtree(folder)

    # every kind of block and inline of the renderer, each holding the HTML
    every = page.evaluate(r"""async (h) => {
        const {renderMarkdown} = await import('/js/markdown.js');
        const md = [`# ${h}`, '', `${h} \`code\` ${h} **${h}**`, '', `- ${h} \`x\``, '',
                    '| a | b |', '|---|---|', `| ${h} | \`${h}\` |`, '',
                    `![${h}](evil.png) [${h}](javascript:alert(1))`, '', '```', h, '```'].join('\n');
        const div = document.createElement('div');
        div.append(renderMarkdown(md, {figureUrl: () => null}));
        return {elements: div.querySelectorAll('b, img, a').length, text: div.textContent,
                blocks: [...div.children].map(c => c.tagName)};
    }""", HOSTILE)
    assert every["blocks"] == ["H1", "P", "UL", "DIV", "P", "PRE"], every["blocks"]
    assert every["elements"] == 0 and every["text"].count(HOSTILE) == 10, every
    assert page.evaluate("window.__xss") is None


def test_a_campaign_started_by_another_client_is_listed_and_followed(page: Page, server: Server):
    """The tab keeps its list fresh while it is open: a campaign POSTed over
    REST appears in the list and, the page following none, on the progress
    card, until its report; a tab left stops asking."""
    open_tab(page, server, token=False)
    expect(page.get_by_test_id("camp-id")).to_have_text("no campaign yet")
    spec = {"preset": "sim3", "repeats": 100, "set": {"duration": 0.5, "metrics_start": 0.0},
            "grid": {"compensator.alpha": [10.0, 20.0]}}
    r = server.http.post("/api/campaigns", json={"spec": spec}, headers=server.auth)
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    expect(page.locator(f"[data-testid=camp-list-row][data-id='{cid}']")).to_be_visible(timeout=10_000)
    expect(page.get_by_test_id("camp-live")).to_have_attribute("data-campaign-id", cid)
    expect(page.get_by_test_id("camp-state")).to_have_text("completed", timeout=120_000)
    expect(page.get_by_test_id("camp-report-body").locator("p").first).to_contain_text("200 samples at",
                                                                                        timeout=60_000)
    # another tab: the list is no longer asked for
    page.get_by_test_id("tab-test").click()
    asked = []
    page.on("request", lambda req: asked.append(req.url) if req.url.endswith("/api/campaigns") else None)
    page.wait_for_timeout(4000)
    assert asked == [], asked


def test_a_campaign_that_ends_between_two_lists_is_followed(page: Page, server: Server):
    """A short campaign can start and end between two of the tab's lists
    (every 3 s): the page following none, the newest campaign that was not
    in the last list is followed all the same, to its report. Written here
    as a finished folder while the tab is open, so that it is never seen
    running."""
    before = len(server.http.get("/api/campaigns").json())
    open_tab(page, server, token=False)
    expect(page.get_by_test_id("camp-list-count")).to_have_text(str(before))   # the first list is in
    rows = page.get_by_test_id("camp-list-row")
    cid = "20991231-235959-sim3-beef"      # the newest name: the list is newest first
    folder = server.campaigns / cid
    try:
        write_finished_campaign(folder)
        expect(rows).to_have_count(before + 1, timeout=10_000)
        expect(page.get_by_test_id("camp-live")).to_have_attribute("data-campaign-id", cid)
        expect(page.get_by_test_id("camp-state")).to_have_text("completed")
        expect(page.get_by_test_id("camp-counts")).to_contain_text("4 of 4 samples done")
        expect(page.get_by_test_id("camp-report-body").locator("h2")).to_have_text("Campaign report",
                                                                                    timeout=60_000)
    finally:
        shutil.rmtree(folder)


NESTED = '''preset = "sim3"
repeats = 2
keep_files = true

[set]
duration = 0.5
rig.tau = 0.02            # a dotted key: the table rig, as tomllib reads it

[grid]
"estimator.P0" = [[1e-6, 1e-4, 1e-2], [1e-6, 1e-3, 1e-1]]
"estimator.discretisation" = ["forward", "exact"]

[random]
n = 3
seed = 7
"estimator.R" = { log_uniform = [1e-12, 1e-8] }
'''


@pytest.mark.parametrize("source", ["docs/campaigns/robustness.toml", "docs/campaigns/qr.toml", "nested", "json"])
def test_a_spec_loaded_into_the_form_is_the_same_spec(page: Page, server: Server, source, tmp_path):
    """A spec file opened (or its text pasted, TOML or the JSON body) fills
    the form; the form then makes the very spec tomllib reads of it, and
    the sample count engine.campaign.spec.plan makes."""
    open_tab(page, server)
    page.get_by_test_id("camp-load").locator("summary").click()
    if source == "json":
        tree = tomllib.loads(NESTED)
        page.get_by_test_id("camp-load-text").fill(json.dumps({"spec": tree, "workers": 2}))
        page.get_by_test_id("camp-load-apply").click()
    else:
        path = REPO / source if source != "nested" else tmp_path / "nested.toml"
        if source == "nested":
            path.write_text(NESTED)
        tree = tomllib.loads(path.read_text())
        page.get_by_test_id("camp-load-file").set_input_files(str(path))
    expect(page.get_by_test_id("camp-sample-count")).to_have_text(f"{len(plan(parse_spec(tree))):,}")
    expect(page.get_by_test_id("camp-load-error")).to_be_hidden()
    toml, body = spec_texts(page)
    if source in ("nested", "json"):   # the form writes the dotted key, which the engine reads alike
        tree["set"] = {"duration": 0.5, "rig.tau": 0.02}
    assert toml == body["spec"] == tree
    assert body.get("workers") == (2 if source == "json" else None)
    expect(page.get_by_test_id("camp-start")).to_be_enabled()


def test_a_spec_that_does_not_parse_leaves_the_form_and_says_where(page: Page, server: Server):
    open_tab(page, server)
    fill_spec(page, repeats=3)
    before = spec_texts(page)
    page.get_by_test_id("camp-load").locator("summary").click()
    page.get_by_test_id("camp-load-text").fill('preset = "sim3"\n[grid]\n"compensator.alpha" = [10 20]\nrepeats = 2\n')
    page.get_by_test_id("camp-load-apply").click()
    expect(page.get_by_test_id("camp-load-error")).to_contain_text("TOML line 3")
    expect(page.get_by_test_id("camp-load-error")).to_contain_text("the form is unchanged")
    assert spec_texts(page) == before
    # it parses, but names what the form cannot take: the rest is loaded, each problem said
    page.get_by_test_id("camp-load-text").fill(json.dumps(
        {"preset": "sim9", "repeats": 4, "bogus": 1, "rehearse": "recordings/nope.mcap",
         "grid": {"compensator.alpha": [10, 20]}}))
    page.get_by_test_id("camp-load-apply").click()
    problems = page.get_by_test_id("camp-load-problem")
    expect(problems).to_have_count(3)
    expect(problems.nth(0)).to_contain_text("unknown key(s) bogus")
    expect(problems.nth(1)).to_contain_text("no recording nope on this server")
    expect(problems.nth(2)).to_contain_text("preset = sim9: not a preset of this server")
    assert spec_texts(page)[1]["spec"] == {"repeats": 4, "grid": {"compensator.alpha": [10, 20]}}


def test_every_value_the_loader_writes_into_the_form_reads_back_the_same(page: Page, server: Server):
    """formValue is parseValue's inverse: a bare word only where it is not
    also JSON (the string "true" stays a string)."""
    open_tab(page, server)
    values = ["true", "false", "null", "exact", "model-based", "a b", 'quote " in', 1e-12, 0.005, 10, True,
              [1, 2], [[1e-6, 1e-4], [1e-3, 1e-1]], ["forward", "exact"]]
    back = page.evaluate("""async (values) => {
        const {formValue, parseValue} = await import('/js/campaign-spec.js');
        return values.map(v => parseValue(formValue(v)));
    }""", values)
    assert back == values
