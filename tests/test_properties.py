"""The probes in the suite (issue 15, item 7): Hypothesis over the run
config and every request body.  Whatever the body holds (lone surrogates,
NaN and infinities, huge numbers, deep nesting, unknown keys, a wrong type
in any string or number field), the answer is never a server error: a JSON
error naming the field, or the route's ordinary answer.

The application in process (``TestClient``); nothing runs: the harness
refuses a valid run with 507 (its ``--min-free-mb`` is above any disk), a
valid campaign with 409 (a campaign is held as running), and a replay is
asked of a recording that does not exist (404).  Each test is bounded
(``max_examples``, ``derandomize``): about 20 s at most on a loaded machine."""
from __future__ import annotations

import json
import typing

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pydantic import BaseModel, ValidationError

from engine.config import RunConfig, describe_validation_error
from engine.presets import PRESETS, build_config
from engine.config import ConfigError
from server.errors import InvalidConfig, safe
from server.services.campaigns import CampaignEntry
from support.app import app_client

BOUNDED = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                          HealthCheck.function_scoped_fixture])

# --- values --------------------------------------------------------------------
surrogates = st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF)
texts = st.one_of(st.text(max_size=20), st.text(st.one_of(surrogates, st.characters()), min_size=1, max_size=8),
                  st.sampled_from(["sim3", "none", "eadc", "sine", "first-order", "../../etc/passwd", "", "NaN"]),
                  st.just("x" * 5000))
numbers = st.one_of(st.integers(-10, 10), st.sampled_from([0, 1, -1, 10 ** 30, -(10 ** 300), 2 ** 63, 10 ** 4000]),
                    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e-300, 1e300, 5e-324]))
leaves = st.one_of(st.none(), st.booleans(), numbers, texts)
values = st.recursive(leaves, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(texts, inner, max_size=4)), max_leaves=12)


def _section(annotation) -> type[BaseModel] | None:
    """The pydantic section a field holds (through Optional), else None."""
    for a in (annotation, *typing.get_args(annotation)):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def tree_of(model: type[BaseModel], depth: int = 0):
    """A dict over ``model``'s own keys (and now and then an unknown one),
    each a nested section or any value."""
    fields = {}
    for name, info in model.model_fields.items():
        section = _section(info.annotation)
        fields[name] = (st.one_of(tree_of(section, depth + 1), values) if section is not None and depth < 3
                        else values)
    known = st.fixed_dictionaries({}, optional=fields)
    return st.one_of(known, st.builds(lambda d, k, v: {**d, k: v}, known, texts, values))


configs = tree_of(RunConfig)


# --- the engine --------------------------------------------------------------
@BOUNDED
@given(configs)
def test_any_config_tree_is_a_config_or_a_validation_error_naming_fields(tree):
    try:
        RunConfig.model_validate(tree)
    except ValidationError as err:
        entries = describe_validation_error(err)
        assert entries
        for e in entries:
            assert isinstance(e["key"], str) and e["key"] and isinstance(e["message"], str) and e["message"]
        sent = InvalidConfig(entries).errors
        json.dumps(safe(sent), allow_nan=False).encode("utf-8")      # what the API would send


@BOUNDED
@given(st.sampled_from(list(PRESETS)), tree_of(RunConfig))
def test_any_overrides_of_a_preset_build_a_config_or_a_config_error(preset, overrides):
    try:
        build_config(preset, overrides)
    except ConfigError as err:
        assert str(err)


# --- the API -----------------------------------------------------------------
@pytest.fixture(scope="module")
def client(tmp_path_factory):
    folder = tmp_path_factory.mktemp("app")
    with app_client(folder, min_free_mb=1e12) as c:        # a valid run is refused, with 507: nothing runs
        (folder / "recordings" / "r1.mcap").write_bytes(b"")
        # a campaign held as running: a valid spec is checked whole, then refused with 409
        held = CampaignEntry("held", folder / "campaigns" / "held", {})
        c.app.state.services.campaigns._active = held
        yield c
        held.finished.set()                                # the app's close waits for a running campaign


# 413: a drawn body above --max-body-kb (256 KiB)
ANSWERS = {"/api/runs": {201, 409, 413, 422, 507}, "/api/recordings/r1/notes": {200, 413, 422},
           "/api/campaigns": {409, 413, 422}, "/api/recordings/nosuch/replay": {404, 413, 422}}


def check(r, url: str) -> None:
    assert r.status_code in ANSWERS[url], (r.status_code, r.text[:500])
    detail = r.json()["detail"] if r.status_code >= 400 else None
    if r.status_code == 422:
        assert detail
        for e in detail:
            assert isinstance(e["key"], str) and e["key"] and isinstance(e["message"], str) and e["message"]
    r.content.decode("utf-8")


def send(client, url: str, body) -> None:
    raw = json.dumps(body)                   # lone surrogates go as \\udXXX escapes, NaN as NaN
    check(client.post(url, content=raw, headers={"Content-Type": "application/json"}), url)


run_bodies = st.one_of(
    st.fixed_dictionaries({"preset": st.one_of(st.sampled_from(list(PRESETS)), texts)},
                          optional={"overrides": st.one_of(configs, values)}),
    st.fixed_dictionaries({"config": st.one_of(configs, values)}, optional={"preset": texts}),
    st.dictionaries(texts, values, max_size=3), values)


@BOUNDED
@given(run_bodies)
def test_post_runs_never_answers_a_server_error(client, body):
    send(client, "/api/runs", body)


@BOUNDED
@given(st.one_of(st.fixed_dictionaries({"text": st.one_of(texts, values)}), st.dictionaries(texts, values), values))
def test_post_notes_never_answers_a_server_error(client, body):
    send(client, "/api/recordings/r1/notes", body)


not_tables = st.sampled_from([None, [], [1.0], "x", 0, True])      # where a spec wants a table
specs = st.fixed_dictionaries({}, optional={
    "preset": st.one_of(st.sampled_from(["sim3", "sim1"]), texts),
    "config": st.one_of(configs, texts), "repeats": numbers, "keep_files": leaves, "rehearse": leaves,
    "set": st.one_of(not_tables, configs, st.dictionaries(st.sampled_from(["duration", "compensator.alpha", "rig.tau"]) | texts,
                                              values, max_size=3)),
    "grid": st.one_of(not_tables, values, st.dictionaries(st.sampled_from(["compensator.alpha", "rig.tau"]) | texts,
                                              st.lists(numbers, max_size=3), max_size=2)),
    "random": st.one_of(not_tables, values)})


@BOUNDED
@given(st.one_of(st.fixed_dictionaries({"spec": specs}, optional={"workers": numbers}),
                 st.fixed_dictionaries({"spec": values}), values))
def test_post_campaigns_never_answers_a_server_error(client, body):
    send(client, "/api/campaigns", body)


@BOUNDED
@given(st.one_of(st.fixed_dictionaries({}, optional={"speed": st.one_of(numbers, leaves),
                                                     "fastest": leaves}), values))
def test_post_replays_never_answers_a_server_error(client, body):
    send(client, "/api/recordings/nosuch/replay", body)


# --- raw bodies: what json.dumps cannot make -------------------------------------
def _nest(depth: int, kind: str) -> str:
    return "[" * depth + "]" * depth if kind == "list" else '{"a":' * depth + "1" + "}" * depth


raw_parts = st.one_of(
    st.builds(_nest, st.integers(1, 40_000), st.sampled_from(["list", "dict"])),
    st.builds(lambda n: "9" * n, st.integers(1, 6000)),
    st.builds(lambda n, e: f"1e{e}" if n else f"-1e{e}", st.booleans(), st.integers(300, 100_000)),
    st.sampled_from(["NaN", "Infinity", "-Infinity", r'"\ud800"', r'"\udfff\ud800"', '"\\u0000"']))


@settings(BOUNDED, max_examples=60)
@given(st.sampled_from(list(ANSWERS)), st.sampled_from(['{"preset": "sim3", "overrides": {"duration": %s}}',
                                                        '{"config": %s}', '{"text": %s}', '{"speed": %s}',
                                                        '{"spec": {"set": {"duration": %s}}}', "%s"]), raw_parts)
def test_raw_bodies_with_deep_nesting_huge_numbers_and_surrogates_never_answer_a_server_error(client, url, wrap, part):
    r = client.post(url, content=(wrap % part).encode(), headers={"Content-Type": "application/json"})
    allowed = ANSWERS[url] | {400}
    assert r.status_code in allowed, (r.status_code, r.text[:500])
    if r.status_code == 400:
        assert any(w in r.json()["detail"] for w in ("nests too deeply", "digits", "not UTF-8"))
    r.content.decode("utf-8")
