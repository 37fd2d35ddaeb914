"""schemathesis over the server's own /openapi.json (item 7): every
operation, a bounded number of generated requests each (and the schema's
examples), against a real ``python -m server.cli serve`` with a token; no
5xx that is not declared, every answer within its declared status codes,
headers and schema, and what needs the token refused without it."""
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from serving import Server

EXAMPLES = 12   # generated requests per operation and phase: keeps the whole test to tens of seconds
TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # with a token: schemathesis also checks that what needs it is refused without it
    srv = Server(tmp_path_factory.mktemp("recordings"), "--max-body-kb", "64", "--token", TOKEN)
    # one finished recording, so the recording routes also meet a real file
    run = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}}, headers=AUTH).json()
    srv.wait_for(run["id"])
    yield srv
    srv.close()


@pytest.fixture
def api_schema(server):
    return schemathesis.openapi.from_url(f"{server.url}/openapi.json")


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_every_operation_answers_as_declared(case, server):
    # a generated config may start a run: keep it short and in fast mode, so
    # the rig is free again for the next case (a busy rig is a declared 409)
    body = case.body if isinstance(case.body, dict) else None
    # positive_data_acceptance is left out: "config" and "overrides" are open
    # objects in the schema (the run config has its own, /api/config/schema),
    # so a request that fits the schema may still be a run config the engine
    # refuses, rightly, with a 422
    response = case.call_and_validate(headers=AUTH,
                                      excluded_checks=[schemathesis.checks.positive_data_acceptance])
    if case.method == "POST" and case.path == "/api/runs" and response.status_code == 201:
        server.http.post(f"/api/runs/{response.json()['id']}/stop", headers=AUTH, timeout=30)
    assert response.status_code < 500 or response.status_code in (503, 507), body
