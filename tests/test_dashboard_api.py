"""The dashboard's REST API over a fake source (no Zenoh): auth, validation, mapping to commands.

Every refused request is checked for its status, for the field its message names, and for having
sent nothing to the swarm.
"""

from __future__ import annotations

import math

import orjson
import pytest
from fastapi.testclient import TestClient

from dashboard.app import create_app
from dashboard.store import Source, SourceUnavailable, Store, SwarmShape
from phalanx.core.metrics import swarm_metrics as metrics
from phalanx.core.scenario import load_scenario
from phalanx.core.wire import AdversaryCommand, AttackMsg, LeaderMsg, NetemCommand, TelemetryMsg, TopologyMsg

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class FakeSource(Source):
    """Records every command; answers like the adversary/netem do."""

    def __init__(self, sc, *, up: bool = True):
        self.store = Store(SwarmShape.of(sc), sample_s=0.01)
        self.run = "test"
        self.connected = True
        self.up = up
        self.sent: list[tuple[str, dict]] = []
        self.n = 0

    def command(self, role: str, payload: bytes, timeout_s: float = 2.0) -> dict:
        if not self.up:
            raise SourceUnavailable(f"{role} did not answer")
        cmd = orjson.loads(payload)
        self.sent.append((role, cmd))
        if role == "adversary" and cmd["op"] == "start":
            ids = []
            for _ in cmd["attack"]["agents"]:
                self.n += 1
                ids.append(f"a{self.n}")
            return {"ok": True, "data": {"ids": ids, "attacks": []}}
        if role == "adversary" and cmd["op"] == "stop" and cmd["id"] == "nope":
            return {"ok": False, "error": "stop: no attack with id 'nope'", "data": {}}
        return {"ok": True, "data": {"attacks": []}}


@pytest.fixture(scope="module")
def sc():
    return load_scenario("paper-case1")


@pytest.fixture()
def src(sc):
    return FakeSource(sc)


@pytest.fixture()
def client(sc, src):
    app = create_app(sc, src, token=TOKEN, design_json={"certificate": {"holds": True}})
    with TestClient(app) as c:
        yield c


GOOD = {"agents": [2, 5], "signal": {"kind": "ramp", "slope": [0.1, 0.2]}, "start_s": None, "duration_s": 10}


# ---- auth ------------------------------------------------------------------------------------

MUTATING = [
    ("post", "/api/attacks", GOOD),
    ("delete", "/api/attacks", None),
    ("delete", "/api/attacks/a1", None),
    ("post", "/api/network", {"topology": "G2"}),
    ("post", "/api/replay", {"op": "pause"}),
]


@pytest.mark.parametrize("method,path,body", MUTATING)
def test_mutating_call_without_token_is_401_and_sends_nothing(client, src, method, path, body):
    r = client.request(method, path, json=body)
    assert r.status_code == 401
    assert r.headers.get("www-authenticate") == "Bearer"
    assert src.sent == []


@pytest.mark.parametrize("method,path,body", MUTATING)
def test_mutating_call_with_wrong_token_is_403_and_sends_nothing(client, src, method, path, body):
    r = client.request(method, path, json=body, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    assert src.sent == []


def test_auth_is_checked_before_the_body(client, src):
    assert client.post("/api/attacks", json={"agents": [99]}).status_code == 401
    assert client.post("/api/attacks", json={"agents": [99]}, headers={"Authorization": "Bearer x"}).status_code == 403
    assert (
        client.post("/api/attacks", json={"agents": [99]}, headers={"Authorization": f"Basic {TOKEN}"}).status_code
        == 401
    )
    assert src.sent == []


def test_reads_need_no_token(client):
    for path in ("/api/health", "/api/state", "/api/series", "/api/attacks", "/api/network", "/api/design", "/"):
        assert client.get(path).status_code == 200, path


# ---- attacks -----------------------------------------------------------------------------------


def test_post_attack_maps_to_one_adversary_start(client, src):
    r = client.post("/api/attacks", json=GOOD, headers=AUTH)
    assert r.status_code == 201
    body = r.json()
    assert body["ids"] == ["a1", "a2"] and body["id"] == "a1,a2" and body["agents"] == [2, 5]
    [(role, cmd)] = src.sent
    assert role == "adversary"
    want = AdversaryCommand.model_validate(
        {
            "op": "start",
            "attack": {
                "agents": [2, 5],
                "signal": {"kind": "ramp", "slope": [0.1, 0.2]},
                "start_s": None,
                "duration_s": 10,
            },
        }
    )
    assert AdversaryCommand.model_validate(cmd) == want


def test_delete_attack_by_returned_id_stops_each(client, src):
    ident = client.post("/api/attacks", json=GOOD, headers=AUTH).json()["id"]
    src.sent.clear()
    assert client.delete(f"/api/attacks/{ident}", headers=AUTH).status_code == 200
    assert [c["id"] for _, c in src.sent] == ["a1", "a2"] and all(c["op"] == "stop" for _, c in src.sent)


def test_delete_unknown_attack_is_404_with_the_adversarys_reason(client):
    r = client.delete("/api/attacks/nope", headers=AUTH)
    assert r.status_code == 404
    assert "no attack with id 'nope'" in r.json()["detail"]


def test_delete_all_attacks_is_clear(client, src):
    assert client.delete("/api/attacks", headers=AUTH).status_code == 200
    assert src.sent == [("adversary", {"op": "clear", "attack": None, "id": None})]


@pytest.mark.parametrize(
    "kind,params",
    [
        ("bias", {"value": [1.0, -1.0]}),
        ("sine", {"amplitude": [1.0, 0.5], "frequency_hz": 0.5}),
        ("polynomial", {"coefficients": [[0.0, 0.0], [0.1, 0.1], [0.01, 0.0]]}),
        ("random_walk", {"max_rate": [0.5, 0.5], "hold_s": 0.2, "seed": 3}),
    ],
)
def test_every_scenario_signal_kind_is_accepted(client, src, kind, params):
    r = client.post("/api/attacks", json={"agents": [1], "signal": {"kind": kind, **params}}, headers=AUTH)
    assert r.status_code == 201, r.text
    assert src.sent[0][1]["attack"]["signal"]["kind"] == kind


def test_random_walk_may_be_spelled_with_a_space(client, src):
    body = {"agents": [1], "signal": {"kind": "random walk", "max_rate": [0.5, 0.5]}}
    assert client.post("/api/attacks", json=body, headers=AUTH).status_code == 201
    assert src.sent[0][1]["attack"]["signal"]["kind"] == "random_walk"


def test_loopback_server_refuses_foreign_host_headers(sc, src):
    app = create_app(sc, src, token=TOKEN, design_json={}, allowed_hosts=["127.0.0.1", "localhost"])
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        assert c.get("/api/health").status_code == 200
        assert c.get("/api/health", headers={"Host": "evil.example"}).status_code == 400


BAD_ATTACKS = [
    ({**GOOD, "agents": [2, 9]}, "agents[1]", "unknown agent 9"),
    ({**GOOD, "agents": [0]}, "agents[0]", "unknown agent 0"),  # the leader is not a follower
    ({**GOOD, "agents": [2, 2]}, "agents[1]", "listed twice"),
    ({**GOOD, "agents": []}, "agents", "at least 1"),
    ({**GOOD, "signal": {"kind": "ramp", "slope": [0.1, 0.2, 0.3]}}, "signal.slope", "expected length 2, got 3"),
    ({**GOOD, "signal": {"kind": "ramp", "slope": [0.1]}}, "signal.slope", "expected length 2, got 1"),
    ({**GOOD, "signal": {"kind": "ramp", "slope": "fast"}}, "signal.slope", "valid list"),
    ({**GOOD, "signal": {"kind": "ramp"}}, "signal.slope", "field required"),
    ({**GOOD, "signal": {"kind": "ramp", "slope": [0.1, 0.2], "speed": 1}}, "signal.speed", "unknown field"),
    ({**GOOD, "signal": {"kind": "laser", "slope": [0.1, 0.2]}}, "signal.kind", "unknown kind 'laser'"),
    ({**GOOD, "signal": {"slope": [0.1, 0.2]}}, "signal.kind", "kinds: ramp"),
    (
        {**GOOD, "signal": {"kind": "sine", "amplitude": [1, 1], "frequency_hz": -1}},
        "signal.frequency_hz",
        "greater than 0",
    ),
    ({**GOOD, "signal": {"kind": "polynomial", "coefficients": []}}, "signal.coefficients", "is empty"),
    (
        {**GOOD, "signal": {"kind": "polynomial", "coefficients": [[1, 2], [3]]}},
        "signal.coefficients[1]",
        "expected length 2",
    ),
    ({**GOOD, "signal": {"kind": "random_walk", "max_rate": [-1, 1]}}, "signal.max_rate", "must be >= 0"),
    ({**GOOD, "duration_s": -1}, "duration_s", "greater than 0"),
    ({**GOOD, "duration_s": 0}, "duration_s", "greater than 0"),
    ({**GOOD, "start_s": -2}, "start_s", "greater than or equal to 0"),
    ({**GOOD, "colour": "red"}, "colour", "unknown field"),
]


@pytest.mark.parametrize("body,field,words", BAD_ATTACKS)
def test_bad_attack_is_422_naming_the_field_and_sends_nothing(client, src, body, field, words):
    r = client.post("/api/attacks", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    j = r.json()
    assert j["field"] == field
    assert j["detail"].startswith(f"{field}: ")
    assert words in j["detail"]
    assert src.sent == []


@pytest.mark.parametrize(
    "raw,field",
    [
        (b'{"agents": [2], "signal": {"kind": "ramp", "slope": [NaN, 0.2]}}', "signal.slope[0]"),
        (b'{"agents": [2], "signal": {"kind": "ramp", "slope": [0.1, Infinity]}}', "signal.slope[1]"),
        (
            b'{"agents": [2], "signal": {"kind": "sine", "amplitude": [1, 1], "frequency_hz": NaN}}',
            "signal.frequency_hz",
        ),
        (b'{"agents": [2], "signal": {"kind": "ramp", "slope": [1, 2]}, "duration_s": Infinity}', "duration_s"),
        (b'{"agents": [2], "signal": {"kind": "ramp", "slope": [1, 2]}, "start_s": -Infinity}', "start_s"),
    ],
)
def test_nan_and_inf_are_refused_naming_the_field(client, src, raw, field):
    r = client.post("/api/attacks", content=raw, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field
    assert "finite" in r.json()["detail"]
    assert src.sent == []


def test_huge_integers_are_refused_naming_the_field(client, src):
    r = client.post(
        "/api/attacks",
        json={"agents": [2], "signal": {"kind": "random_walk", "max_rate": [1, 1], "seed": 2**70}},
        headers=AUTH,
    )
    assert r.status_code == 422 and r.json()["field"] == "signal.seed"
    r = client.post("/api/replay", json={"op": "step", "n": 2**64}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "n"
    assert src.sent == []


def test_invalid_json_is_422(client, src):
    r = client.post("/api/attacks", content=b"{not json", headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["field"] == "body"
    assert src.sent == []


def test_body_over_the_limit_is_413_and_sends_nothing(client, src):
    big = {**GOOD, "signal": {"kind": "polynomial", "coefficients": [[0.0, 0.0]] * 5000}}
    r = client.post("/api/attacks", json=big, headers=AUTH)
    assert r.status_code == 413
    assert "exceeds" in r.json()["detail"]

    def chunks():  # no Content-Length: the limit holds for a streamed body too
        for _ in range(100):
            yield b" " * 1024

    r = client.post("/api/attacks", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 413
    assert src.sent == []


def test_swarm_not_answering_is_503_not_a_crash(sc):
    src = FakeSource(sc, up=False)
    src.store.alive["adversary/0"] = True  # alive, yet silent: an overloaded machine
    app = create_app(sc, src, token=TOKEN, design_json={})
    with TestClient(app) as c:
        r = c.post("/api/attacks", json=GOOD, headers=AUTH)
        assert r.status_code == 503 and "did not answer" in r.json()["detail"]
        assert r.headers["Retry-After"] == "2"
        assert c.get("/api/attacks").json()["source"] == "cache"


def test_a_process_not_connected_is_409_not_503(sc):
    app = create_app(sc, FakeSource(sc, up=False), token=TOKEN, design_json={})
    with TestClient(app) as c:
        r = c.post("/api/network", json={"topology": "G2"}, headers=AUTH)
        assert r.status_code == 409
        assert r.json()["detail"] == (
            "netem: netem/0 is not connected (no liveliness token: starting after a restart, or stopped)"
        )


def test_fault_in_force_follows_the_record():
    from dashboard.deps import fault_in_force

    def f(i, op, state="applied", target="netem/0"):
        return {"id": f"f{i}", "op": op, "state": state, "target": target}

    assert fault_in_force([], "netem/0") is None
    assert fault_in_force([f(1, "pause")], "netem/0") == (
        'netem/0 is paused by fault f1; POST /api/faults {"op": "resume"} brings it back'
    )
    assert fault_in_force([f(1, "pause"), f(2, "resume")], "netem/0") is None
    assert fault_in_force([f(1, "pause"), f(1, "pause", "expired")], "netem/0") is None
    assert "killed by fault f1" in fault_in_force([f(1, "kill")], "netem/0")
    assert fault_in_force([f(1, "kill"), f(2, "restart")], "netem/0") is None
    assert fault_in_force([f(1, "kill", target="agent/3")], "netem/0") is None
    died = {**f(3, "died", "died"), "detail": "exit code -9; the run goes on without it (--on-failure continue)"}
    assert fault_in_force([died], "netem/0").startswith("netem/0 died (exit code -9")


# ---- network -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "body,want",
    [
        ({"topology": "G2"}, {"op": "topology", "name": "G2"}),
        ({"schedule": "resume"}, {"op": "resume"}),
        ({"partition": [[1, 2, 3], [4, 5, 6]]}, {"op": "partition", "groups": [[1, 2, 3], [4, 5, 6]]}),
        ({"loss": {"edges": "all", "p": 0.2}}, {"op": "loss", "edges": "all", "p": 0.2}),
        (
            {"loss": {"edges": [[1, 2]], "p": 0.5, "model": "gilbert"}},
            {"op": "loss", "edges": [[1, 2]], "p": 0.5, "model": "gilbert"},
        ),
        ({"heal": True}, {"op": "heal"}),
    ],
)
def test_network_commands_map_to_netem(client, src, body, want):
    r = client.post("/api/network", json=body, headers=AUTH)
    assert r.status_code == 200, r.text
    [(role, cmd)] = src.sent
    assert role == "netem"
    assert NetemCommand.model_validate(cmd) == NetemCommand.model_validate(want)


@pytest.mark.parametrize(
    "body,field,words",
    [
        ({"topology": "G9"}, "topology", "unknown topology 'G9' (known: G1, G2, G3)"),
        ({"schedule": "pause"}, "schedule", "'resume'"),
        ({"partition": [[1, 2], [2, 3]]}, "partition[1][0]", "already in group 0"),
        ({"partition": [[1, 77]]}, "partition[0][1]", "unknown agent 77"),
        ({"partition": [[]]}, "partition[0]", "is empty"),
        ({"loss": {"edges": "all", "p": 1.5}}, "loss.p", "less than or equal to 1"),
        ({"loss": {"edges": "all"}}, "loss.p", "field required"),
        ({"loss": {"edges": [[1, 2, 3]], "p": 0.1}}, "loss.edges[0]", "at most 2"),
        ({"loss": {"edges": [[1, 0]], "p": 0.1}}, "loss.edges[0]", "not a follower"),
        ({}, "", "exactly one of"),
        ({"topology": "G1", "heal": True}, "", "exactly one of"),
    ],
)
def test_bad_network_body_is_422_and_sends_nothing(client, src, body, field, words):
    r = client.post("/api/network", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert (r.json()["field"] or "") == field
    assert words in r.json()["detail"]
    assert src.sent == []


def test_replay_commands_are_forwarded_and_checked(client, src):
    assert client.post("/api/replay", json={"op": "seek", "t": 2.5}, headers=AUTH).status_code == 200
    assert src.sent == [("replay", {"op": "seek", "t": 2.5})]
    r = client.post("/api/replay", json={"op": "seek"}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "t"
    r = client.post("/api/replay", json={"op": "rewind"}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "op"
    assert len(src.sent) == 1


# ---- reads over a filled store -------------------------------------------------------------


def _fill(store: Store, sc, n_ticks: int = 50, dt: float = 0.01):
    """Telemetry of made-up states; returns the (t, E) the paper's metric gives at each tick."""
    import numpy as np

    rng = np.random.default_rng(1)
    C0 = np.array(sc.leader_dynamics.C0)
    out = []
    for k in range(n_ticks):
        t = k * dt
        x = np.array([math.cos(t), math.sin(t)])
        store.add_leader(LeaderMsg(leader=0, tick=k, t=t, x=x.tolist(), y=(C0 @ x).tolist()))
        ys, yhs, zetas = [], [], []
        for a in sc.follower_ids:
            y, yh, zeta = rng.normal(size=2), rng.normal(size=2), x + rng.normal(scale=0.1, size=2)
            ys.append(y), yhs.append(yh), zetas.append(zeta)
            store.add_attack(AttackMsg(agent=a, tick=k, t=t, ya=[0.1 * t, 0.2 * t], active=["a1"] if a == 2 else []))
            store.add_telemetry(
                TelemetryMsg(
                    agent=a,
                    tick=k,
                    t=t,
                    method="resilient",
                    y=y.tolist(),
                    yh=yh.tolist(),
                    zeta=zeta.tolist(),
                    xhat=[0, 0],
                    ya_hat=[0.1 * t, 0.0],
                    eps_hat=[0, 0],
                    u=[0],
                )
            )
        e, E, est, _ = metrics(np.array(ys), np.array(yhs), x[None, :], np.array(zetas), sc.gammas(), C0)
        out.append((t, E, est, np.linalg.norm(e, axis=1)))
    store.add_topology(
        TopologyMsg(
            tick=n_ticks - 1,
            t=(n_ticks - 1) * dt,
            topology="G2",
            mode="forced",
            edges=[[0, 1], [1, 2]],
            delivered={"0->1": 5},
            dropped={"1->3": 7},
        )
    )
    return out


def test_series_and_state_carry_the_papers_metrics(client, src, sc):
    want = _fill(src.store, sc)
    s = client.get("/api/series").json()
    got = dict(zip(s["t"], s["E"], strict=True))
    assert len(s["t"]) == len(want)  # a sample closes as soon as every follower has reported
    for t, E, est, err in want:
        k = s["t"].index(t)
        assert got[t] == pytest.approx(E, rel=1e-9)
        assert s["estimator_error"][k] == pytest.approx(est, rel=1e-9)
        assert [s["errors"][str(a)][k] for a in sc.follower_ids] == pytest.approx(list(err), rel=1e-9)
    st = client.get("/api/state").json()
    assert st["tick"] == 49 and st["topology"]["name"] == "G2" and st["topology"]["mode"] == "forced"
    assert st["topology"]["dropped"] == {"1->3": 7}
    agent2 = next(a for a in st["agents"] if a["id"] == 2)
    assert agent2["attacked"] and agent2["ya"] == pytest.approx([0.049, 0.098])
    assert agent2["ya_hat"] == pytest.approx([0.049, 0.0])
    assert st["E"] == pytest.approx(want[-1][1], rel=1e-9)


def test_state_carries_the_detectors_alarms(client, src, sc):
    """With a detector every agent's telemetry carries its statistic and alarms (issue 20, item 5);
    without one /api/state says so (null), and old telemetry still decodes."""
    assert client.get("/api/state").json()["detector"] is None
    for k, a in enumerate(sc.follower_ids):
        src.store.add_telemetry(
            TelemetryMsg(
                agent=a,
                tick=10,
                t=0.01,
                method="resilient",
                y=[0, 0],
                yh=[0, 0],
                zeta=[0, 0],
                xhat=[0, 0],
                ya_hat=[0, 0],
                eps_hat=[],
                u=[0],
                detector="chi2",
                statistic=float(k),
                alarm=False,
                threshold=13.8,
                alarms=k,
                alarm_ticks=[9] if a == 3 else [],
            )
        )
    st = client.get("/api/state").json()
    assert st["detector"] == "chi2" and st["threshold"] == pytest.approx(13.8)
    by_id = {ag["id"]: ag for ag in st["agents"]}
    assert by_id[3]["alarm"] is True and by_id[2]["alarm"] is False  # alarmed since the previous record
    assert [by_id[a]["alarms"] for a in sc.follower_ids] == list(range(len(sc.follower_ids)))
    assert by_id[5]["statistic"] == pytest.approx(4.0)


def test_series_since_and_downsampling(client, src, sc):
    _fill(src.store, sc, n_ticks=200)
    s = client.get("/api/series", params={"since": 1.0}).json()
    assert s["t"] and min(s["t"]) > 1.0
    s = client.get("/api/series", params={"max_points": 10}).json()
    assert len(s["t"]) <= 10 and s["t"] == sorted(s["t"])
    s = client.get("/api/series", params={"min_dt": 0.1}).json()
    assert all(b - a >= 0.1 - 1e-9 for a, b in zip(s["t"], s["t"][1:], strict=False))
    s = client.get("/api/series", params={"agents": "2", "attack": True, "max_points": 5}).json()
    assert list(s["errors"]) == ["2"] and list(s["attack"]) == ["2"]
    assert len(s["attack"]["2"]["true"]) == len(s["t"])
    for bad in ({"since": "nan"}, {"max_points": 0}, {"agents": "2;drop"}):
        r = client.get("/api/series", params=bad)
        assert r.status_code == 422, bad


def test_health_lists_the_scenarios_processes(client, src):
    src.store.set_alive("agent/1", True)
    h = client.get("/api/health").json()
    assert h["status"] == "ok"
    assert h["processes"]["agent/1"] is True and h["processes"]["agent/2"] is False
    assert {"netem/0", "adversary/0", "leader/0"} <= set(h["processes"])


def test_openapi_documents_the_api(client):
    spec = client.get("/openapi.json").json()
    for path in (
        "/api/health",
        "/api/state",
        "/api/series",
        "/api/attacks",
        "/api/attacks/{attack_id}",
        "/api/network",
        "/api/design",
        "/api/replay",
    ):
        assert path in spec["paths"], path
    assert spec["paths"]["/api/attacks"]["post"]["security"]
    assert client.get("/docs").status_code == 200


def test_static_page_and_chart_library_come_from_this_server(client):
    html = client.get("/").text
    assert 'src="/static/plotly.min.js"' in html and "http" not in html.split("<body>")[0].replace("http-equiv", "")
    js = client.get("/static/plotly.min.js")
    assert js.status_code == 200 and len(js.content) > 1_000_000 and b"plotly" in js.content[:2000].lower()


def test_time_going_back_restarts_the_series(sc):
    """A replay that seeks back (or a restarted run) starts the series over instead of freezing."""
    src = FakeSource(sc)
    _fill(src.store, sc, n_ticks=300)  # t up to 2.99 s
    assert src.store.epoch == 0 and max(src.store.series()["t"]) == pytest.approx(2.99)
    _fill(src.store, sc, n_ticks=20)  # t from 0 again
    s = src.store.series()
    assert src.store.epoch == 1 and max(s["t"]) == pytest.approx(0.19) and len(s["t"]) == 20


def test_an_agent_lagging_behind_does_not_restart_the_series(sc):
    src = FakeSource(sc)
    _fill(src.store, sc, n_ticks=300)
    late = TelemetryMsg(
        agent=3,
        tick=5,
        t=0.05,
        method="resilient",
        y=[0, 0],
        yh=[0, 0],
        zeta=[0, 0],
        xhat=[0, 0],
        ya_hat=[0, 0],
        eps_hat=[0, 0],
        u=[0],
    )
    src.store.agent_t[2] = 0.04  # agent 3 has only reached t = 0.04 (it lags the others by ~3 s)
    src.store.add_telemetry(late)
    assert src.store.epoch == 0 and max(src.store.series()["t"]) == pytest.approx(2.99)


def test_zenohs_timeout_reply_is_silence_not_a_refusal():
    """A paused netem's queryable still matches: Zenoh answers the query with the error "Timeout";
    that is no refusal by netem (409 "netem refused: Timeout" was the answer): ``ask`` says
    nobody answered, which the dashboard turns into a 503 (test_swarm_not_answering_is_503_not_a_crash)."""
    from types import SimpleNamespace

    from phalanx.shell.node import NoAnswer, ask

    def session(*replies):
        return SimpleNamespace(get=lambda key, payload, timeout: iter(replies))

    def err(text):
        return SimpleNamespace(ok=None, err=SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: text.encode())))

    with pytest.raises(NoAnswer, match=r"^nobody answered on phalanx/r/ctl/netem within 2 s$"):
        ask(session(err("Timeout")), "phalanx/r/ctl/netem", b"{}", 2.0)
    with pytest.raises(NoAnswer):
        ask(session(), "phalanx/r/ctl/netem", b"{}", 2.0)
    refused = ask(session(err("denied by policy")), "phalanx/r/ctl/netem", b"{}", 2.0)
    assert (refused.ok, refused.error) == (False, "denied by policy")
    ok = SimpleNamespace(ok=SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: b'{"ok": true}')), err=None)
    assert ask(session(ok), "phalanx/r/ctl/netem", b"{}", 2.0).ok is True


def test_a_body_not_utf8_is_the_one_line_422_like_any_body_not_json(client, src):
    for body in (b"\xff\xfe{", b"not json"):
        r = client.post("/api/network", content=body, headers={**AUTH, "Content-Type": "application/json"})
        assert r.status_code == 422, body
        assert r.json()["field"] == "body" and r.json()["detail"].startswith("body: invalid JSON")
    assert src.sent == []


def test_a_random_walk_redrawn_faster_than_a_millisecond_is_refused(client, src):
    """hold_s 6e-306 was accepted and its table (t / hold_s rows) killed the adversary."""
    body = {"agents": [1], "signal": {"kind": "random_walk", "max_rate": [0.5, 0.5], "hold_s": 6e-306}}
    r = client.post("/api/attacks", json=body, headers=AUTH)
    assert r.status_code == 422
    assert r.json()["detail"].startswith("signal.hold_s: Input should be greater than or equal to 0.001")
    spec = client.get("/openapi.json").json()["components"]["schemas"]["AttackRequest"]
    walk = next(o for o in spec["properties"]["signal"]["oneOf"] if o["title"] == "Signal_random_walk")
    assert walk["properties"]["hold_s"]["minimum"] == 0.001
    assert src.sent == []
