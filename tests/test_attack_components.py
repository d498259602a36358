"""Attacks as components (issue 20, item 3): the built-ins are registered as a user's are, a
user's component (``module:Class``) runs through the scenario, the simulator's steppers and the
adversary's book like a built-in, and what it returns is checked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fastapi.testclient import TestClient

from adversary.logic import AttackBook
from phalanx.core.attack import AttackComponent, attack_class, canonical, form_fields, kinds
from phalanx.core.attacks import AttackSchedule
from phalanx.core.components import BUILTIN, ComponentError
from phalanx.core.errors import ScenarioError
from phalanx.core.scenario import scenario_from_dict
from phalanx.core.simulate import simulate
from phalanx.core.wire import AdversaryCommand, AttackSpec

BUILTINS = ("ramp", "bias", "sine", "polynomial", "random_walk", "none", "replay", "worst-case")


def with_attacks(d, attacks):
    data = d.scenario.model_dump(mode="json")
    data["attacks"] = attacks
    return dataclasses.replace(d, scenario=scenario_from_dict(data))


def test_the_built_ins_are_components_each_in_a_module_of_its_own():
    assert tuple(BUILTIN["attacks"]) == BUILTINS
    assert kinds()[: len(BUILTINS)] == list(BUILTINS)
    modules = {attack_class(k).__module__ for k in BUILTINS}
    assert len(modules) == len(BUILTINS) and all(m.startswith("phalanx.core.attack_kinds.") for m in modules)
    assert all(issubclass(attack_class(k), AttackComponent) and attack_class(k).name == k for k in BUILTINS)
    # the pyproject's entry points are the same table
    import tomllib
    from pathlib import Path

    py = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert py["project"]["entry-points"]["phalanx.attacks"] == BUILTIN["attacks"]


def test_names_are_found_however_they_are_spelled():
    assert canonical("random walk") == canonical("random-walk") == canonical("Random_Walk") == "random_walk"
    assert canonical("worst_case") == "worst-case"
    assert canonical("laser") is None
    assert canonical("attack_examples:Decay") == "attack_examples:Decay"


def test_phalanx_components_lists_the_attacks(capsys):
    from phalanx.cli.main import main

    assert main(["components", "attacks"]) == 0
    out = capsys.readouterr().out
    for k in BUILTINS:
        assert f"  {k} " in out
    assert "worst-case" in out and "params: amplitude" in out
    assert "phalanx.core.attack_kinds.replay:Replay" in out


def test_a_users_signal_with_an_exosystem_is_jumped_over_exactly(case1_design):
    d = with_attacks(
        case1_design,
        [{"agent": 2, "signal": {"kind": "attack_examples:Decay", "value": [1.0, -2.0], "rate": 0.7}, "start_s": 0.3}],
    )
    a = simulate(d, "resilient", duration_s=2.0, stepper="ticks")
    b = simulate(d, "resilient", duration_s=2.0)
    assert b.extra["stepper"] == "events"
    np.testing.assert_array_equal(a.attack_true, b.attack_true)
    np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-10 * np.abs(a.y).max())
    k = np.searchsorted(a.times, 1.3)
    np.testing.assert_allclose(a.attack_true[1, k], np.array([1.0, -2.0]) * np.exp(-0.7 * 1.0), rtol=1e-12)


def test_a_users_signal_without_one_is_stepped_tick_by_tick(case1_design):
    d = with_attacks(
        case1_design, [{"agent": 1, "signal": {"kind": "attack_examples:Square", "amplitude": [1, 2], "period_s": 0.4}}]
    )
    r = simulate(d, "resilient", duration_s=1.0)
    assert r.extra["stepper"] == "ticks"
    with pytest.raises(ValueError, match=r"attacks\[0\] is a attack_examples:Square signal \(not generated"):
        simulate(d, "resilient", duration_s=0.1, stepper="events")
    assert np.array_equal(r.attack_true[0, [5, 25]], [[1, 2], [-1, -2]])


def test_a_users_strategy_reads_the_sensor_and_is_told_the_run(case1_design):
    d = with_attacks(case1_design, [{"agent": 3, "signal": {"kind": "attack_examples:Gain", "k": -0.25}}])
    r = simulate(d, "standard", duration_s=0.5, dt=0.002)
    np.testing.assert_allclose(r.attack_true[2], -0.25 * r.y[2], rtol=1e-12, atol=1e-15)
    assert not np.any(r.attack_true[[0, 1, 3, 4, 5]])
    sched = AttackSchedule.from_attacks(d.scenario.attacks, 2, dt=0.002, method="standard", design=d)
    ctx = sched.entries[0].component.seen
    assert (ctx.agent, ctx.p, ctx.dt, ctx.method, ctx.field) == (3, 2, 0.002, "standard", "attack.signal")
    assert ctx.need_design("x") is d


def test_what_a_component_returns_is_checked(case1_design):
    d = with_attacks(case1_design, [{"agent": 1, "signal": {"kind": "attack_examples:BadShape"}}])
    with pytest.raises(ComponentError, match=r"^attacks\[0\]\.signal: attack 'attack_examples:BadShape': value"):
        simulate(d, "resilient", duration_s=0.1)
    d = with_attacks(case1_design, [{"agent": 1, "signal": {"kind": "attack_examples:BadExosystem"}}])
    with pytest.raises(ComponentError, match=r"^attacks\[0\]\.signal: .*exosystem Phi is 3x3, expected 2x2"):
        simulate(d, "resilient", duration_s=0.1)


def test_a_components_own_check_names_its_field(case1_design):
    data = case1_design.scenario.model_dump(mode="json")
    data["attacks"] = [
        {"agent": 1, "signal": {"kind": "attack_examples:Square", "amplitude": [1, 1], "period_s": 5000}}
    ]
    with pytest.raises(ScenarioError, match=r"attacks\[0\]\.signal\.period_s: longer than any run"):
        scenario_from_dict(data)
    data["attacks"][0]["signal"] = {"kind": "attack_examples:NotAnAttack"}
    with pytest.raises(
        ScenarioError, match=r"attacks\[0\]\.signal\.kind: attack 'attack_examples:NotAnAttack' is not an"
    ):
        scenario_from_dict(data)


def test_random_walk_draws_are_the_same_in_the_adversary_and_the_simulator(case1):
    data = case1.model_dump(mode="json")
    data["attacks"] = [
        {"agent": 2, "signal": {"kind": "random walk", "max_rate": [0.5, 1.0], "hold_s": 0.2, "seed": 7}}
    ]
    sc = scenario_from_dict(data)
    assert sc.attacks[0].signal.kind == "random_walk"
    t = np.arange(0, 20001) * 0.001
    ref = AttackSchedule.from_attacks(sc.attacks, 2).value(t)
    book = AttackBook(sc, 2)
    for k in (19900, 0, 7123, 3300):  # any order: each value is a pure function of (seed, hold index, output)
        np.testing.assert_array_equal(book.value(2, float(t[k])), ref[k])
    other = AttackSchedule.from_attacks(
        [sc.attacks[0].model_copy(update={"signal": sc.attacks[0].signal.model_copy(update={"seed": 8})})], 2
    ).value(t)
    assert np.abs(other - ref).max() > 0.1


def test_commands_name_installed_attacks_only(case1):
    """A command from the network does not make the adversary import a module it names."""
    r = AttackBook(case1, 2).command(
        AdversaryCommand(
            op="start", attack=AttackSpec(agents=[1], signal={"kind": "attack_examples:Decay", "value": [1, 1]})
        ),
        0.0,
    )
    assert not r.ok and r.error.startswith(
        "attack.signal.kind: 'attack_examples:Decay': a module:Class attack is named"
    )


def test_rest_validates_through_the_same_component(case1):
    from test_dashboard_api import AUTH, TOKEN, FakeSource

    from dashboard.app import create_app

    src = FakeSource(case1)
    with TestClient(create_app(case1, src, token=TOKEN, design_json={})) as client:
        r = client.post(
            "/api/attacks", json={"agents": [1], "signal": {"kind": "worst-case", "amplitude": 0.2}}, headers=AUTH
        )
        assert r.status_code == 201, r.text
        assert src.sent[-1][1]["attack"]["signal"] == {"kind": "worst-case", "amplitude": 0.2}
        bad = [
            ({"kind": "worst-case", "amplitude": 0}, "signal.amplitude", "greater than 0"),
            ({"kind": "worst-case"}, "signal.amplitude", "field required"),
            (
                {"kind": "attack_examples:Decay", "value": [1, 1]},
                "signal.kind",
                "named in a scenario, not started by command",
            ),
            ({"kind": "bias", "value": [1, 2, 3]}, "signal.value", "expected length 2, got 3"),
        ]
        for signal, field, words in bad:
            r = client.post("/api/attacks", json={"agents": [1], "signal": signal}, headers=AUTH)
            assert r.status_code == 422 and r.json()["field"] == field and words in r.json()["detail"], r.text
        cfg = client.get("/api/config").json()
    assert "worst-case" in cfg["kinds"] and "replay" not in cfg["kinds"] and "none" not in cfg["kinds"]
    assert cfg["attack_fields"]["worst-case"] == [["amplitude", "number", "0.1"]]
    assert cfg["attack_fields"]["ramp"][0] == ["slope", "vector", "0.1, 0.2"]


def test_the_schema_follows_each_attacks_parameters():
    import jsonschema

    from phalanx.core.method import scenario_schema
    from phalanx.core.scenario import load_scenario

    schema = scenario_schema(attacks=list(BUILTINS))
    rules = schema["$defs"]["Attack"]["properties"]["signal"]["allOf"]
    assert [r["if"]["properties"]["kind"]["const"] for r in rules] == list(BUILTINS)
    data = load_scenario("paper-case1").model_dump(mode="json")
    data["attacks"] = [{"agent": 1, "signal": {"kind": "worst-case", "amplitude": 0.2}}]
    jsonschema.validate(data, schema)
    data["attacks"][0]["signal"]["amplitude"] = -1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, schema)
    data["attacks"][0]["signal"] = {"kind": "sine", "amplitude": [1, 1]}  # frequency_hz missing
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, schema)


def test_form_fields_follow_the_output_size():
    assert form_fields("sine", 3)[0] == ("amplitude", "vector", "1.0, 1.0, 1.0")
    assert form_fields("polynomial", 1) == [("coefficients", "vectors", "0.0 | 0.1")]
