"""Schemathesis against the dashboard's OpenAPI schema, every check: no request, however odd,
gets a 5xx; every answer is the status and the shape the schema documents (one-line errors
{detail, field}); a request the schema allows is accepted, one it forbids is refused; a 405 says
which methods the path takes. The rules the schema cannot hold are the run's own (issue 21, item 6):

- an agent in two groups of a partition (JSON Schema has no uniqueness across arrays);
- a body over the size limit is refused with 413 before it is read (schemathesis's negative-data
  check does not count 413 as a refusal).

Runs the app in-process over the fake source of :mod:`tests.test_dashboard_api` (the swarm
answers every command), with the bearer token. The endless SSE stream is left out.
"""

from __future__ import annotations

import re

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from test_dashboard_api import AUTH, TOKEN, FakeSource, _fill

from dashboard.app import create_app
from phalanx.core.scenario import load_scenario

_sc = load_scenario("paper-case1")
_src = FakeSource(_sc)
_fill(_src.store, _sc, n_ticks=30)
app = create_app(_sc, _src, token=TOKEN, design_json={"certificate": {"holds": True}})
schema = schemathesis.openapi.from_asgi("/openapi.json", app).exclude(path="/api/stream")

# refusals of rules only the run can check (the module docstring); anything else fails the test
DYNAMIC = [re.compile(r"partition\[\d+\]\[\d+\]: agent \d+ is already in group \d+")]


def _dynamic(response) -> bool:
    if response is None:
        return False
    if response.status_code == 413:
        return True
    if response.status_code != 422:
        return False
    try:
        detail = response.json().get("detail", "")
    except ValueError:
        return False
    return any(p.search(detail) for p in DYNAMIC)


@schema.parametrize()
@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_check(case):
    response = case.call(headers=AUTH)
    if _dynamic(response):
        return
    case.validate_response(response)  # every check schemathesis has


@schema.parametrize()
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_without_token(case):
    response = case.call_and_validate(checks=[not_a_server_error])
    if case.method.upper() in ("POST", "DELETE"):
        # never accepted without the right token (schemathesis also sends made-up ones: 403)
        assert 400 <= response.status_code < 500
