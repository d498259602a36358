"""Schemathesis against the dashboard's OpenAPI schema: no request, however odd, gets a 5xx.

Runs the app in-process over the fake source of :mod:`tests.test_dashboard_api` (the swarm
answers every command), with the bearer token, so mutating routes get past auth and their body
validation is what is exercised. The endless SSE stream is left out.
"""

from __future__ import annotations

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


@schema.parametrize()
@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error(case):
    case.call_and_validate(headers=AUTH, checks=[not_a_server_error])


@schema.parametrize()
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_without_token(case):
    response = case.call_and_validate(checks=[not_a_server_error])
    if case.method.upper() in ("POST", "DELETE"):
        # never accepted without the right token (schemathesis also sends made-up ones: 403)
        assert 400 <= response.status_code < 500
