"""Schemathesis against the dashboard's OpenAPI schema, every check: no request, however odd,
gets a 5xx; every answer is the status and the shape the schema documents (one-line errors
{detail, field}); a request the schema allows is accepted, one it forbids is refused; a 405 says
which methods the path takes. The rules the schema cannot hold are the run's own (issue 21, item 6):

- an agent in two groups of a partition (JSON Schema has no uniqueness across arrays);
- a body over the size limit is refused with 413 before it is read (schemathesis's negative-data
  check does not count 413 as a refusal).

Runs the app in-process over the fake source of :mod:`tests.test_dashboard_api`, with faults that
act as ``phalanx up``'s do (schemathesis pauses and kills netem and the adversary through
``POST /api/faults``; against a live swarm that turned the next command into a 5xx): a process
held down by a fault does not answer, and the API says so with a 409 naming the fault. The
endless SSE stream is left out.
"""

from __future__ import annotations

import re

import orjson
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from test_dashboard_api import AUTH, TOKEN, FakeSource, _fill

from dashboard.app import create_app
from dashboard.deps import fault_in_force
from dashboard.store import SourceUnavailable
from phalanx.core.scenario import load_scenario


class FaultyFake(FakeSource):
    """FakeSource plus ``phalanx up``'s faults: a paused or killed netem/adversary is silent."""

    def __init__(self, sc):
        super().__init__(sc)
        self.faults: list[dict] = []
        names = [f"agent/{i}" for i in sc.follower_ids] + [f"leader/{k}" for k in sc.leader_ids]
        self.store.alive.update({n: True for n in [*names, "netem/0", "adversary/0"]})

    def command(self, role: str, payload: bytes, timeout_s: float = 2.0) -> dict:
        cmd = orjson.loads(payload)
        if role == "up" and cmd["op"] != "list":
            self.faults.append({"id": f"f{len(self.faults) + 1}", "state": "applied", **cmd})
            self.faults = self.faults[-4:]  # so that later examples find the processes back
        elif role == "up":
            return {"ok": True, "data": {"faults": list(self.faults), "policy": "stop"}}
        elif fault_in_force(self.faults, f"{role}/0") is not None:
            raise SourceUnavailable(f"{role}: nobody answered within {timeout_s:g} s")
        return super().command(role, payload, timeout_s)


_sc = load_scenario("paper-case1")
_src = FaultyFake(_sc)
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
