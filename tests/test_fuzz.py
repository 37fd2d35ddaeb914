"""schemathesis over the server's own /openapi.json (item 7): every
operation, a bounded number of generated requests each, positive and
negative, against a real ``python -m server.cli serve`` with a token; no
5xx that is not declared, every answer within its declared status codes,
headers and schema, and what needs the token refused without it.

schemathesis is driven through its plain API (``get_all_operations`` and a
hypothesis ``@given`` per operation), not through its pytest fixture loader:
``schemathesis.pytest.from_fixture`` reads pytest's private
``request.node._nodeid``, which pytest 9.2 removed (schemathesis 4.32.5:
AttributeError at schemathesis/pytest/lazy.py).  The plain API depends on no
pytest internals, so what a fresh install resolves keeps working."""
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode

pytestmark = pytest.mark.slow   # schemathesis over every operation


EXAMPLES = 12   # generated requests per operation and mode: keeps the whole test to tens of seconds
TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# positive_data_acceptance is left out: "config" and "overrides" are open
# objects in the schema (the run config has its own, /api/config/schema), so
# a request that fits the schema may still be a run config the engine
# refuses, rightly, with a 422
EXCLUDED = [schemathesis.checks.positive_data_acceptance]


@pytest.fixture(scope="module")
def server(serve):
    # with a token: schemathesis also checks that what needs it is refused without it
    srv = serve("--max-body-kb", "64", "--token", TOKEN)
    # one finished recording, so the recording routes also meet a real file
    run = srv.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}},
                        headers=AUTH, timeout=60).json()
    srv.wait_for(run["id"])
    return srv


def check_operation(operation, server) -> None:
    """Hypothesis over one operation: positive and negative cases, each
    answered as the schema declares and never with an undeclared 5xx."""
    cases = st.one_of(operation.as_strategy(GenerationMode.POSITIVE),
                      operation.as_strategy(GenerationMode.NEGATIVE))

    @given(case=cases)
    @settings(max_examples=2 * EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
              derandomize=True, database=None)
    def answers_as_declared(case):
        body = case.body if isinstance(case.body, dict) else None
        response = case.call_and_validate(headers=AUTH, excluded_checks=EXCLUDED)
        # a generated config may start a run: stop it, so the rig is free
        # again for the next case (a busy rig is a declared 409)
        if case.method == "POST" and case.path == "/api/runs" and response.status_code == 201:
            server.http.post(f"/api/runs/{response.json()['id']}/stop", headers=AUTH, timeout=30)
        assert response.status_code < 500 or response.status_code in (503, 507), body

    answers_as_declared()


def test_every_operation_answers_as_declared(server):
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    failures, checked = [], []
    for result in schema.get_all_operations():
        operation = result.ok()
        checked.append(operation.label)
        try:
            check_operation(operation, server)
        # every operation is checked and all failures reported together;
        # schemathesis raises its FailureGroup, a BaseExceptionGroup
        except (Exception, BaseExceptionGroup) as exc:
            failures.append(f"{operation.label}:\n{exc}")
    # the walk reached the API, not an empty schema: runs, recordings, campaigns, presets
    assert any("/api/runs" in label for label in checked), checked
    assert len(checked) >= 20, checked
    assert not failures, "\n\n".join(failures)
