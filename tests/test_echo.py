"""Errors never crash the echo (issue 15, item 4): whatever a request body
holds, the answer is a JSON error that names the field and can be sent:
lone UTF-16 surrogates (in a value or a key), NaN and the infinities,
nesting 20,000-100,000 deep, integers of 5000 digits, very long strings.
The application in process (``TestClient``): no socket is needed for this."""
from __future__ import annotations

import json

import pytest

from server.errors import ECHO_CHARS, MAX_DEPTH, echo, safe, safe_text
from support.app import app_client

H = {"Content-Type": "application/json"}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    folder = tmp_path_factory.mktemp("app")
    with app_client(folder) as c:
        (folder / "recordings" / "r1.mcap").write_bytes(b"")   # an id for the notes route
        yield c


def post(client, url: str, raw: str):
    return client.post(url, content=raw.encode("utf-8", "surrogatepass"), headers=H)


SURROGATE_BODIES = [
    ("/api/runs", r'{"preset": "\ud800"}', "preset"),
    ("/api/runs", r'{"\ud800": 1}', "\\ud800"),
    ("/api/runs", r'{"preset": "sim3", "overrides": {"rig": {"\udfff": 1}}}', "overrides.rig.\\udfff"),
    ("/api/runs", r'{"preset": "sim3", "overrides": {"dt": "x\udc00"}}', "overrides.dt"),
    ("/api/runs", r'{"config": {"excitation": {"file": "\ud800.csv"}}}', "config.excitation.file"),
    ("/api/runs", r'{"config": {"schedule": ["\ud800"]}}', "config.schedule.0"),
    ("/api/recordings/r1/notes", r'{"text": "notes \ud800"}', "text"),
    ("/api/recordings/r1/notes", r'{"\ud800": ""}', "\\ud800"),
    ("/api/campaigns", r'{"spec": {"preset": "\udc00"}}', "spec.preset"),
    ("/api/campaigns", r'{"spec": {"set": {"\ud800": 1}}}', "spec.set.\\ud800"),
    ("/api/recordings/r1/replay", r'{"\ud800": true}', "\\ud800"),
]


@pytest.mark.parametrize("url, raw, key", SURROGATE_BODIES)
def test_a_lone_surrogate_gets_a_422_naming_its_key(client, url, raw, key):
    r = post(client, url, raw)
    assert r.status_code == 422, r.text
    (e,) = r.json()["detail"]
    assert e["key"] == key and "surrogate" in e["message"]
    r.content.decode("utf-8")                  # the answer is UTF-8 text


def test_a_surrogate_pair_is_text(client):
    r = post(client, "/api/recordings/r1/notes", r'{"text": "\ud83d\ude00 fine"}')
    assert r.status_code == 200 and r.json()["text"] == "\U0001F600 fine"


@pytest.mark.parametrize("raw, value", [
    (r'{"config": {"dt": NaN}}', "NaN"),
    (r'{"config": {"duration": Infinity}}', "Infinity"),
    (r'{"config": {"duration": -Infinity}}', "-Infinity"),
    (r'{"config": {"dt": 1e400}}', "Infinity"),
])
def test_nan_and_infinities_are_named_in_the_echo(client, raw, value):
    r = post(client, "/api/runs", raw)
    assert r.status_code == 422, r.text
    (e,) = r.json()["detail"]
    assert e["value"] == value and "finite" in e["message"]


@pytest.mark.parametrize("raw", [
    "[" * 100_000 + "]" * 100_000,                                          # 200 kB, under the body cap
    '{"config": ' + "[" * 20_000 + "]" * 20_000 + "}",
    '{"preset": "sim3", "overrides": ' + '{"a":' * 20_000 + "1" + "}" * 20_000 + "}",
], ids=["list-100k", "list-20k", "dict-20k"])
def test_deep_nesting_is_refused_saying_so(client, raw):
    for url in ("/api/runs", "/api/campaigns", "/api/recordings/r1/notes"):
        r = post(client, url, raw)
        assert r.status_code == 400, r.text
        assert "nests too deeply" in r.json()["detail"] and str(MAX_DEPTH) in r.json()["detail"]


@pytest.mark.parametrize("url, wrap", [("/api/runs", '{"config": %s}'), ("/api/campaigns", '{"spec": {"set": %s}}'),
                                       ("/api/recordings/r1/notes", '{"text": "", "x": %s}')])
def test_nesting_the_parser_reads_but_no_body_needs_is_a_422(client, url, wrap):
    depth = 200                                             # below the JSON reader's limit
    r = post(client, url, wrap % ("[" * depth + "]" * depth))
    assert r.status_code == 422, r.text
    (e,) = r.json()["detail"]
    assert f"more than {MAX_DEPTH} levels" in e["message"] and e["value"] is None


def test_an_integer_of_5000_digits_is_refused_saying_so(client):
    r = post(client, "/api/runs", '{"config": {"dt": %s}}' % ("9" * 5000))
    assert r.status_code == 400
    assert "integer of more than 4300 digits" in r.json()["detail"]
    r = post(client, "/api/runs", '{"config": {"dt": %s}}' % ("9" * 4000))   # read, then refused for its key
    assert r.status_code == 422
    (e,) = r.json()["detail"]
    assert e["key"] == "dt" and e["value"] == "an integer of 4000 digits"


def test_a_long_key_and_a_long_message_are_cut(client):
    r = post(client, "/api/runs", json.dumps({"preset": "sim3", "overrides": {"k" * 50_000: 1}}))
    assert r.status_code == 422 and len(r.content) < 4000
    r = post(client, "/api/runs", json.dumps({"preset": "p" * 100_000}))
    assert r.status_code == 422 and len(r.content) < 4000


def test_safe_and_echo_never_fail_to_encode():
    for value in ["\ud800", {"\udfff": float("nan")}, [float("inf"), -float("inf")], 10 ** 1000,
                  "x" * 10_000, {"a": {"b": ["\udc00" * 3]}}, (1.0, "\ud800")]:
        for out in (safe(value), echo(value)):
            json.dumps(out, allow_nan=False).encode("utf-8")
    assert safe_text("a\ud800b") == "a\\ud800b"
    assert safe(float("nan")) == "NaN" and echo(float("nan")) == "NaN"
    assert len(echo("y" * 10_000)) < ECHO_CHARS + 60


@pytest.mark.parametrize("table", ["set", "grid", "random"])
@pytest.mark.parametrize("value", [None, [1, 2], "alpha", 3])
def test_a_campaign_table_that_is_no_table_is_a_422(client, table, value):
    """Found by tests/test_properties.py: {"spec": {"grid": null}} was a 500."""
    r = client.post("/api/campaigns", json={"spec": {"preset": "sim3", table: value}})
    assert r.status_code == 422, r.text
    (e,) = r.json()["detail"]
    assert e["key"] == "spec" and f"{table} = " in e["message"] and "a table of dotted keys" in e["message"]
