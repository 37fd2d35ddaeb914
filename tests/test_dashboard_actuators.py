"""The dashboard of a run with two actuators (issue 21, items 4 and 6), in
Debian's Chromium against a real ``eadc serve``: actuator 2's history plots
beside actuator 1's, the DOFs asked and imposed, the synchronisation
figures, two sets of interlock margin bars whose peaks are the run's own
file's; a one-actuator run's page has none of it, element for element."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.marths import criteria
from engine.recording import load
from support.browser import ARTIFACTS, VIEWPORT, Page, Server, expect, field, open_dashboard

pytestmark = pytest.mark.slow   # the console in the browser

MARGINS_2 = ["abs_r_2", "abs_y_2", "abs_F_2", "abs_error_2", "rate_2"]
DISPLAY_RATE = 500     # eadc serve's --display-rate default: windows per simulated second


# each plot's series: legend label -> (the file's column or difference, scale to the plot's unit,
# decimals the legend shows), and the colours drawn on top (d_2 and y_2 lie under r_2 and F_2)
SERIES = {
    "plot-tau-2": {"tau_hat_2": ("tau_hat_2", 1e3, 2)},
    "plot-k-2": {"k_hat_2": ("k_hat_2", 1, 3)},
    "plot-error-2": {"y_2 − d_2": (("y_2", "d_2"), 1e3, 2)},
    "plot-dry-2": {"d_2 desired": ("d_2", 1e3, 2), "r_2 command": ("r_2", 1e3, 2), "y_2 measured": ("y_2", 1e3, 2),
                   "F_2": ("F_2", 1e-3, 2)},
    "plot-dofs": {"X asked": ("X_target", 1e3, 3), "X imposed": ("X", 1e3, 3),
                  "θ asked": ("theta_target", 1e3, 3), "θ imposed": ("theta", 1e3, 3)},
    "plot-sync": {"X imposed − asked": (("X", "X_target"), 1e3, 3),
                  "θ imposed − asked": (("theta", "theta_target"), 1e3, 3)},
}
DRAWN = {"plot-tau-2": ["#1f77b4"], "plot-k-2": ["#1f77b4"], "plot-error-2": ["#c2185b"],
         "plot-dry-2": ["#e0a400", "#9467bd"], "plot-dofs": ["#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd"],
         "plot-sync": ["#1f77b4", "#9467bd"]}


def legend_under_cursor(page: Page, plot_id: str, fraction: float) -> dict[str, str]:
    """The plot's legend (label -> value) with the cursor at ``fraction`` of its width."""
    over = page.locator(f"#{plot_id} .u-over")
    over.scroll_into_view_if_needed()
    box = over.bounding_box()
    over.hover(position={"x": box["width"] * fraction, "y": box["height"] / 2})
    page.wait_for_function("""(id) => document.querySelector(`#${id} .u-legend .u-value`).textContent !== '–'""",
                           arg=plot_id)
    return page.evaluate("""(id) => Object.fromEntries([...document.querySelectorAll(`#${id} .u-legend tr.u-series`)]
        .map(r => [r.querySelector('.u-label').textContent, r.querySelector('.u-value').textContent]))""", plot_id)


def series_pixels(page: Page, plot_id: str, colour: str) -> int:
    """Pixels of the plot's canvas within a few levels of a series' colour:
    that series has drawn data (the axes, grid and text are grey)."""
    return page.evaluate("""([id, hex]) => {
        const want = [1, 3, 5].map(i => parseInt(hex.slice(i, i + 2), 16));
        const c = document.querySelector(`#${id} canvas`);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i + 3] > 200 && want.every((v, j) => Math.abs(d[i + j] - v) < 24)) n++;
        return n;
    }""", [plot_id, colour])


def layout(page: Page) -> list:
    """The Test tab's run, safety and history cards as elements: tag, id,
    test id, class and the plots' titles (not the values they show)."""
    return page.evaluate("""() => [...document.querySelectorAll('.live, .live *, .safety, .safety *, .plots-card, .plots-card *')]
        .map(n => [n.tagName, n.id, n.dataset.testid || '', typeof n.className === 'string' ? n.className : '',
                   n.classList.contains('u-title') ? n.textContent : '',
                   Object.keys(n.dataset).filter(k => !['state', 'peak', 'fraction', 'points', 'range', 'target',
                                                           'runId', 'recordingId', 'verdict'].includes(k)).join()])""")


def run_on_page(page: Page, server: Server, preset: str, duration: str, load_page: bool = True) -> dict:
    """A run of ``preset`` started from the page (``load_page``: on a page
    loaded afresh; else on the page as it is, which followed the run before)."""
    server.wait_until_idle(60)
    if load_page:
        open_dashboard(page, server, preset)
    else:
        page.select_option("[data-testid=preset]", preset)
    before = page.get_by_test_id("run-id").get_attribute("data-run-id")
    field(page, "duration").fill(duration)
    page.get_by_test_id("start").click()
    page.wait_for_function("""(before) => {
        const id = document.querySelector('[data-testid=run-id]');
        return id.dataset.runId && id.dataset.runId !== before
            && document.querySelector('[data-testid=run-state]').dataset.state === 'completed';
    }""", arg=before, timeout=120_000)
    run_id = page.get_by_test_id("run-id").get_attribute("data-run-id")
    assert run_id != before
    return server.wait_for(run_id)


def sig(v: float) -> str:
    """A value as the page's fmtSig writes it (web/js/format.js), for v >= 1."""
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.1f}" if abs(v) >= 10 else f"{v:.2f}"


def last_second_peak(x: np.ndarray, t: np.ndarray, every: int) -> float:
    """The largest |x| over the windows whose first step is in the last
    second of the samples, as the page reads "the last 1 s" (its windows
    of ``every`` steps: peaks between two samples included)."""
    firsts = np.arange(0, len(x), every)
    recent = firsts[t[firsts] >= t[firsts[-1]] - 1.0]
    return float(np.abs(x[recent[0]:]).max())


def test_two_actuators_show_each_actuator_the_dofs_and_their_margins(page: Page, server: Server, browser):
    """A 3 s maRTHS run from the page: actuator 2's tau_hat, k_hat, y - d,
    d / r / y / F plots and the DOFs' two are drawn, titled by actuator;
    actuator 2's margin bars peak at the file's |r_2|, rate ... maxima; the
    synchronisation numbers read the file's last second.  Then a sim3 run
    on the same page: every actuator-2 element is gone, and the cards are
    those of a page that never saw two actuators."""
    status = run_on_page(page, server, "marths", "3")
    assert status["actuators"] == 2
    rec = load(Path(status["recording"]))
    s, dt = rec.signals, rec.config["dt"]

    for plot_id, colours in DRAWN.items():
        expect(page.get_by_test_id(plot_id)).to_be_visible()
        drawn = [series_pixels(page, plot_id, c) for c in colours]
        assert min(drawn) > 100, f"{plot_id}: a series has no drawn data ({dict(zip(colours, drawn))})"
    # the values under the cursor are the file's at that sample's step, in the plot's unit
    every = max(1, round(1 / (dt * DISPLAY_RATE)))
    firsts = np.arange(0, rec.n_steps, every)
    for plot_id, series in SERIES.items():
        for fraction in (0.3, 0.7):
            legend = legend_under_cursor(page, plot_id, fraction)
            k = firsts[np.argmin(np.abs(s["t"][firsts] - float(legend["t (s)"])))]
            assert abs(s["t"][k] - float(legend["t (s)"])) <= 5e-4
            for label, (column, scale, decimals) in series.items():
                x = s[column[0]][k] - s[column[1]][k] if isinstance(column, tuple) else s[column][k]
                assert abs(float(legend[label].replace("−", "-")) - x * scale) <= 0.51 * 10.0 ** -decimals, \
                    (plot_id, label, legend[label], x * scale)
    expect(page.locator("#plot-tau .u-title")).to_have_text("τ̂ (ms) · actuator 1")
    expect(page.locator("#plot-tau-2 .u-title")).to_have_text("τ̂ (ms) · actuator 2")
    expect(page.locator("#plot-dofs .u-title")).to_contain_text("X (mm) and θ (mrad), asked and imposed")
    # side by side: actuator 2's plot on the row of actuator 1's
    one, two = page.get_by_test_id("plot-dry").bounding_box(), page.get_by_test_id("plot-dry-2").bounding_box()
    assert abs(one["y"] - two["y"]) < 2 and two["x"] > one["x"] + one["width"] / 2, (one, two)

    # two sets of margin bars, against the same rig.safety; each peak is the file's
    expect(page.get_by_test_id("margin-group-1")).to_have_text("actuator 1")
    expect(page.get_by_test_id("margin-group-2")).to_have_text("actuator 2")
    r, y, F = s["r_2"], s["y_2"], s["F_2"]
    r_prev = np.r_[0.0, r[:-1]]
    peaks = {"abs_r_2": np.abs(r).max(), "abs_y_2": np.abs(y).max(), "abs_F_2": np.abs(F).max(),
             "abs_error_2": np.abs(r_prev - y).max(), "rate_2": (np.abs(r - r_prev) / dt).max()}
    limit = {"abs_r_2": "max_r", "abs_y_2": "max_y", "abs_F_2": "max_F", "abs_error_2": "max_error", "rate_2": "max_rate"}
    for key in MARGINS_2:
        row = page.get_by_test_id(f"margin-{key}")
        expect(row).to_have_count(1)
        assert float(row.get_attribute("data-peak")) == peaks[key], key
        assert float(row.get_attribute("data-fraction")) == pytest.approx(peaks[key] / status["safety"][limit[key]],
                                                                          abs=1e-4), key
    assert float(page.get_by_test_id("margin-rate").get_attribute("data-peak")) != peaks["rate_2"]  # actuator 1's own

    # the synchronisation figures: the run is over, so "the last 1 s" is its last second
    x_peak = last_second_peak(s["X"] - s["X_target"], s["t"], every)
    theta_peak = last_second_peak(s["theta"] - s["theta_target"], s["t"], every)
    assert float(page.get_by_test_id("sync-X").get_attribute("data-peak")) == pytest.approx(x_peak, rel=1e-12)
    assert float(page.get_by_test_id("sync-theta").get_attribute("data-peak")) == pytest.approx(theta_peak, rel=1e-12)
    expect(page.get_by_test_id("sync-X-more")).to_contain_text("RMS")
    expect(page.get_by_test_id("tau-hat-2")).not_to_have_text("–")
    # the inter-actuator delay of the last whole second, as the criteria give it on the file
    w = round(1 / dt)
    # 3 s: the window that ends at 2 s is the last whole one (delays 2 and 0 there: a field mixed up shows)
    rows = slice(2 * w - w + 1, 2 * w + 1)
    d1 = criteria.finddelay(s["d"][rows], s["y"][rows])
    d2 = criteria.finddelay(s["d_2"][rows], s["y_2"][rows])
    assert d1 != d2, (d1, d2)
    expect(page.get_by_test_id("sync-delay")).to_have_text(str(d2 - d1))
    expect(page.get_by_test_id("sync-delays")).to_have_text(f"actuator 1 {d1}, actuator 2 {d2} samples (to 2 s)")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard_marths.png"), full_page=True)

    # a one-actuator run after it, on the same page: nothing of actuator 2 is left
    run_on_page(page, server, "sim3", "1", load_page=False)
    assert page.locator("[data-actuators2]").count() == 0
    for plot_id in SERIES:
        expect(page.get_by_test_id(plot_id)).to_have_count(0)
    expect(page.locator("#margins .margin")).to_have_count(6)
    expect(page.locator("#plot-tau .u-title")).to_have_text("τ̂ (ms)")
    assert page.get_attribute("#plots", "data-actuators") is None
    after = layout(page)

    fresh = browser.new_context(viewport=VIEWPORT)
    try:
        other = fresh.new_page()
        run_on_page(other, server, "sim3", "1")
        assert len(after) > 200                   # the cards, their plots and legends
        assert layout(other) == after, "a one-actuator run's cards differ after a run with two actuators"
        assert other.locator("[data-actuators2]").count() == 0
    finally:
        fresh.close()


def test_each_actuators_margin_bars_read_against_its_own_limits(page: Page, server: Server):
    """A maRTHS run with actuator 2's own max_r (rig.actuators[1].safety,
    0.2 m against rig.safety's 0.25) and each actuator's own alpha (80,
    20; a field only while the compensator has an alpha), typed into the
    form: before the run
    the form's plan shows actuator 2's |r| bar at 0.2 m and actuator 1's
    at 0.25 m; the run started from the page has that actuator_safety, and
    its bars read each peak over its own actuator's limit.  sim3's form
    and page have no actuator fields and no second set of bars."""
    server.wait_until_idle(60)
    # before the run: the form's plan (POST /api/config/plan) lays out a set of bars per actuator
    open_dashboard(page, server, "marths")
    expect(page.get_by_test_id("margin-group-2")).to_have_text("actuator 2")
    plan = server.http.post("/api/config/plan", json={"preset": "marths", "overrides": {}}).json()
    for key, limit in (("abs_r", "max_r"), ("abs_r_2", "max_r"), ("abs_y_2", "max_y"), ("abs_error_2", "max_error")):
        i = 1 if key.endswith("_2") else 0
        expect(page.get_by_test_id(f"margin-{key}").locator(".margin-text")).to_have_text(
            f"limit {sig(plan['actuator_safety'][i][limit] * 1e3)} mm")
    own = field(page, "rig.actuators.1.safety.max_r")
    expect(own).to_be_visible()
    expect(own).to_have_value("")                   # empty: rig.safety's
    expect(own).to_have_attribute("placeholder", "rig.safety's")
    page.select_option("[data-testid=preset]", "sim3")             # one actuator: its page, as it was
    expect(page.locator("#margins [data-actuators2]")).to_have_count(0)
    expect(page.get_by_test_id("margin-abs_r_2")).to_have_count(0)
    expect(own).to_be_hidden()
    expect(field(page, "rig.feedback")).to_be_hidden()            # the maRTHS rig's own choice
    page.select_option("[data-testid=preset]", "marths")
    expect(field(page, "rig.feedback")).to_have_value("model")
    field(page, "duration").fill("30")
    # each actuator's own alpha: while the compensator has an alpha (coupled, eadc), not with none
    alpha = [field(page, f"rig.actuators.{i}.compensator.alpha") for i in (0, 1)]
    expect(alpha[0]).to_be_visible()
    field(page, "compensator.kind").select_option("none")
    expect(alpha[0]).to_be_hidden()
    expect(alpha[1]).to_be_hidden()
    field(page, "compensator.kind").select_option("coupled")
    alpha[0].fill("80")
    alpha[1].fill("20")
    own.fill("0.2")
    expect(page.get_by_test_id("margin-abs_r_2").locator(".margin-text")).to_have_text("limit 200 mm")
    expect(page.get_by_test_id("margin-abs_r").locator(".margin-text")).to_have_text("limit 250 mm")
    expect(page.get_by_test_id("overrides")).to_contain_text("rig.actuators.1.safety.max_r = 0.2")
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("run-state")).to_have_attribute("data-state", "running", timeout=30_000)
    run_id = page.get_by_test_id("run-id").get_attribute("data-run-id")
    expect(page.get_by_test_id("run-state")).to_have_attribute("data-state", "completed", timeout=120_000)
    status = server.wait_for(run_id)
    assert [a["max_r"] for a in status["actuator_safety"]] == [0.25, 0.2] and status["safety"]["max_r"] == 0.25
    assert status["config"]["rig"]["actuators"][0]["safety"]["max_r"] is None    # actuator 1: rig.safety's
    assert [a["compensator"]["alpha"] for a in status["config"]["rig"]["actuators"]] == [80, 20]
    for key, limit in (("abs_r", 0.25), ("abs_r_2", 0.2)):
        row = page.get_by_test_id(f"margin-{key}")
        peak = float(row.get_attribute("data-peak"))
        assert float(row.get_attribute("data-fraction")) == pytest.approx(peak / limit, abs=1e-4), key
        expect(row.locator(".margin-text")).to_contain_text(f"of {limit * 1e3:g} mm")
    # a limit the schema refuses is said beside its field, and nothing starts
    own.fill("-1")
    expect(page.get_by_test_id("error-rig.actuators.1.safety.max_r")).to_be_visible()
    expect(page.get_by_test_id("start")).to_be_disabled()


COMPARE_2 = ["compare-tau-2", "compare-error-2", "compare-X", "compare-theta"]


def compare(page: Page, ids: list[str]) -> None:
    """The compare view of ``ids``, chosen in the Recordings tab as it is."""
    page.get_by_test_id("tab-recordings").click()
    clear = page.locator("#compare-clear")
    if clear.is_visible():
        clear.click()
    for rec_id in ids:
        page.locator(f"[data-testid=recording-row][data-id='{rec_id}']").get_by_test_id("compare-select").check()
    page.get_by_test_id("compare-open").click()
    # the rows are made after the plots: once they are these recordings', so are the plots
    rows = page.get_by_test_id("compare").get_by_test_id("compare-row")
    expect(rows).to_have_count(len(ids))
    for rec_id in ids:
        expect(rows.and_(page.locator(f"[data-id='{rec_id}']"))).to_have_count(1)


def test_the_compare_view_overlays_actuator_2_and_the_dofs_of_a_recording_with_two(page: Page, server: Server):
    """A maRTHS recording beside a sim3 one: actuator 2's tau_hat and y - d
    and the DOFs' imposed-minus-asked errors are overlaid, drawn from the
    maRTHS recording alone, and the table gains actuator 2's J2, sync and
    J7 of X and theta; two sim3 recordings get none of those plots or
    columns."""
    ids = {}
    for name, preset in (("marths", "marths"), ("sim3", "sim3"), ("sim3 again", "sim3")):
        server.wait_until_idle(60)
        r = server.http.post("/api/runs", json={"preset": preset, "overrides": {"duration": 1}})
        assert r.status_code == 201, r.text
        ids[name] = server.wait_for(r.json()["id"])["recording_id"]

    open_dashboard(page, server, "sim3")
    compare(page, [ids["marths"], ids["sim3"]])
    colours = ["#1f77b4", "#d62728"]       # web/js/plots.js PALETTE: the first two recordings
    for plot_id in COMPARE_2:
        plot = page.get_by_test_id(plot_id)
        expect(plot).to_have_attribute("data-series", "1")          # the maRTHS recording's line only
        assert int(plot.get_attribute("data-points")) > 100
        drawn = sum(series_pixels(page, plot_id, c) for c in colours)
        assert drawn > 100, f"{plot_id} has no drawn data"
    # under the cursor: a bucket's minimum or maximum of the maRTHS recording's signal (its /signals body)
    body = server.http.get(f"/api/recordings/{ids['marths']}/signals?points=1200").json()
    half = body["every"] * body["dt"] / 2
    for plot_id, name in (("compare-tau-2", "tau_hat_2"), ("compare-X", "X_error"), ("compare-theta", "theta_error")):
        legend = list(legend_under_cursor(page, plot_id, 0.5).values())     # t, then the recordings in order
        t, times = float(legend[0]), np.array(body["t"])
        i = int(np.argmin(np.minimum(np.abs(times - t), np.abs(times + half - t))))   # the bucket: its min or its max
        env = body["signals"][name]
        shown = float(legend[1].replace("−", "-"))
        assert min(abs(shown - env["min"][i] * 1e3), abs(shown - env["max"][i] * 1e3)) <= 5.1e-4, \
            (plot_id, legend, env["min"][i], env["max"][i])
        assert legend[2] == "–"                                 # the sim3 recording has no such signal
    expect(page.locator("#compare-tau .u-title")).to_have_text("τ̂ (ms) · actuator 1")
    expect(page.locator("#compare-X .u-title")).to_have_text("X imposed − asked (mm)")
    expect(page.get_by_test_id("compare-tau")).to_have_attribute("data-series", "2")
    # the table: actuator 2's J2, sync and J7 of X and theta, as the recording's metrics say
    metrics = server.http.get(f"/api/recordings/{ids['marths']}").json()["metrics"]
    rows = page.get_by_test_id("compare").get_by_test_id("compare-row")
    for key, digits in (("J2_2", 2), ("sync", 0), ("J7_X", 2), ("J7_theta", 2)):
        cells = rows.get_by_test_id(f"compare-{key}")
        expect(cells).to_have_text([f"{metrics[key]:.{digits}f}", "–"])     # the sim3 row has none
    assert metrics["J2_2"] != metrics["J2_1"] and metrics["J7_X"] != metrics["J7_theta"]
    heads = page.locator("#compare thead th").all_text_contents()     # the name, then its unit
    assert heads[-4:] == ["J2 · act. 2%", "syncsamples", "J7 X%", "J7 θ%"], heads

    compare(page, [ids["sim3"], ids["sim3 again"]])        # on the same page: the plots of two go
    assert page.locator("#compare [data-actuators2]").count() == 0
    assert page.locator("#compare thead th").count() == 11        # the table as it was
    for plot_id in COMPARE_2:
        expect(page.get_by_test_id(plot_id)).to_have_count(0)
    expect(page.locator("#compare-tau .u-title")).to_have_text("τ̂ (ms)")
