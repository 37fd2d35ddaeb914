"""The dashboard form's fields of a section with kinds follow the schema's
tagged unions (issue 16): a field shows only while its section's kind has
it, and a run sends only the chosen kind's fields (headless Chromium
against a real ``eadc serve`` on a loopback port, as tests/test_dashboard.py)."""
from __future__ import annotations

from support.browser import Page, Server, expect, field, open_dashboard  # noqa: F401


def test_rig_and_compensator_fields_follow_the_chosen_kind(page: Page, server: Server):
    open_dashboard(page, server, "sim3")
    for key in ("rig.tau", "rig.k", "compensator.alpha"):
        expect(field(page, key)).to_be_visible()
    for key in ("rig.kp", "rig.specimen", "rig.host", "compensator.tau", "compensator.delay"):
        expect(field(page, key)).to_be_hidden()

    field(page, "rig.kind").select_option("servo-hydraulic")
    expect(field(page, "rig.kp")).to_be_visible()
    expect(field(page, "rig.kp")).to_have_value("800")      # the kind's default: sim3 has no kp
    expect(field(page, "rig.specimen")).to_be_visible()
    expect(field(page, "rig.tau")).to_be_hidden()
    field(page, "rig.kind").select_option("openfresco-tcp")
    expect(field(page, "rig.host")).to_be_visible()
    expect(field(page, "rig.kp")).to_be_hidden()
    field(page, "rig.kind").select_option("first-order")

    field(page, "compensator.kind").select_option("model-based")   # eq. (19) with a fixed tau and k
    for key in ("compensator.tau", "compensator.k", "compensator.alpha"):
        expect(field(page, key)).to_be_visible()
    expect(field(page, "compensator.inverse")).to_be_hidden()
    field(page, "compensator.kind").select_option("ats")
    expect(field(page, "compensator.delay")).to_be_visible()
    expect(field(page, "compensator.alpha")).to_be_hidden()
    field(page, "compensator.kind").select_option("eadc")
    field(page, "compensator.feedback").select_option("pi")
    expect(field(page, "compensator.feedback_limit")).to_be_visible()   # a when: that is not about a kind


def test_a_run_of_another_kind_sends_only_that_kinds_fields(page: Page, server: Server):
    """sim3 switched to the servo-hydraulic rig and no compensation: the
    request holds the new kinds and their own fields only (the preset's
    first-order and eadc fields are the server's to drop), and it runs."""
    server.wait_until_idle()
    open_dashboard(page, server, "sim3")
    field(page, "duration").fill("1")
    field(page, "rig.kind").select_option("servo-hydraulic")
    field(page, "rig.kp").fill("400")
    field(page, "compensator.kind").select_option("none")
    overrides = page.get_by_test_id("overrides")
    expect(overrides).to_contain_text("rig.kind = \"servo-hydraulic\"")
    expect(overrides).to_contain_text("rig.kp = 400")
    expect(overrides).to_contain_text("compensator.kind = \"none\"")
    text = overrides.inner_text()
    for other in ("rig.tau", "rig.k ", "rig.host", "compensator.alpha", "compensator.inverse"):
        assert other not in text, text

    with page.expect_response(lambda r: r.url.endswith("/api/runs") and r.request.method == "POST") as answer:
        page.get_by_test_id("start").click()
    body = answer.value.request.post_data_json
    assert body["overrides"]["compensator"] == {"kind": "none"}
    assert body["overrides"]["rig"]["kind"] == "servo-hydraulic" and body["overrides"]["rig"]["kp"] == 400
    assert not {"tau", "k", "host", "port"} & set(body["overrides"]["rig"])
    assert answer.value.status == 201, answer.value.text()
    expect(page.get_by_test_id("run-state")).to_have_attribute("data-state", "completed", timeout=30_000)
    config = server.http.get(f"/api/runs/{answer.value.json()['id']}").json()["config"]
    assert config["rig"]["kind"] == "servo-hydraulic" and config["rig"]["kp"] == 400 and "tau" not in config["rig"]
    assert config["compensator"] == {"kind": "none"}


def test_a_field_two_kinds_share_is_checked_by_the_chosen_kinds_schema(page: Page, server: Server):
    """rig.host: openfresco-tcp's is required, marths' may be empty (the plant
    simulated in process): the empty field stops Start for the first only."""
    open_dashboard(page, server, "marths")
    expect(field(page, "rig.host")).to_be_visible()
    expect(field(page, "rig.host")).to_have_value("")
    expect(page.get_by_test_id("start")).to_be_enabled()
    field(page, "rig.kind").select_option("openfresco-tcp")
    field(page, "rig.host").fill("x")
    field(page, "rig.host").fill("")
    expect(page.get_by_test_id("error-rig.host")).to_have_text("required")
    expect(page.get_by_test_id("start")).to_be_disabled()
    expect(page.get_by_test_id("start")).to_have_attribute("title", "fix the marked field first: rig.host")
