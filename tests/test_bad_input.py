"""Malformed scenarios: one clear line naming the field, exit code 2, never a traceback."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from importlib import resources

import pytest
import yaml

from phalanx.cli.main import main

BASE = yaml.safe_load(resources.files("phalanx.core.presets").joinpath("paper-case1.yaml").read_text())


def mutate(path: str, value):
    data = copy.deepcopy(BASE)
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.lstrip("-").isdigit() else node[p]
    last = parts[-1]
    if value is DELETE:
        if last.isdigit():
            del node[int(last)]
        else:
            del node[last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return data


DELETE = object()

CASES = [
    # (id, mutation path, value, expected fragment of the message)
    ("A not square", "followers.3.A", [[1, 1, 0], [0, -1, 1]], "followers[3].A: expected a square matrix, got 2x3"),
    ("B wrong rows", "followers.0.B", [[0], [1], [2]], "followers[0].B: expected 2x?, got 3x1"),
    ("C wrong cols", "followers.3.C", [[1, 0], [0, 1]], "followers[3].C: expected 2x3, got 2x2"),
    ("outputs differ", "followers.2.C", [[1, 0]], "followers[2].C: has 1 outputs but the leader's C0 has 2"),
    ("ragged matrix", "followers.1.A", [[1, 1], [0]], "followers[1].A: rows of different lengths"),
    ("NaN in A", "followers.0.A", [[1, float("nan")], [0, -1]], "followers[0].A: contains NaN or inf"),
    ("inf in x0", "followers.0.x0", [float("inf"), 0], "followers[0].x0: contains NaN or inf"),
    ("x0 wrong length", "followers.4.x0", [1, 2], "followers[4].x0: expected length 3, got 2"),
    ("zeta0 wrong length", "followers.4.zeta0", [1, 2, 3], "followers[4].zeta0: expected length 2, got 3"),
    ("h0 wrong length", "followers.0.h0", [1], "followers[0].h0: expected length 2, got 1"),
    ("K1 wrong shape", "followers.0.gains.K1", [[1, 2, 3]], "followers[0].gains.K1: expected 1x2, got 1x3"),
    ("L wrong shape", "followers.3.gains.L", [[1, 2], [3, 4]], "followers[3].gains.L: expected 3x2, got 2x2"),
    ("M wrong shape", "followers.0.gains.M", [[1]], "followers[0].gains.M: expected 2x2, got 1x1"),
    ("Ch wrong shape", "followers.0.Ch", [[1, 0, 0], [0, 1, 0]], "followers[0].Ch: expected 2x2, got 2x3"),
    ("string in matrix", "followers.0.A", [["a", 1], [0, 1]], "followers[0].A[0][0]: Input should be a valid number"),
    ("unknown field", "followers.0.colour", "red", "followers[0].colour: unknown field"),
    ("missing A", "followers.0.A", DELETE, "followers[0].A: field required"),
    ("duplicate id", "followers.1.id", 1, "followers[1].id: duplicate id 1"),
    ("follower id equals leader id", "followers.0.id", 0, "followers[0].id: duplicate id 0"),
    ("empty swarm", "followers", [], "followers: the swarm is empty"),
    ("no leaders", "leaders", [], "leaders: give at least one leader"),
    ("leader x0 length", "leaders.0.x0", [1, 2, 3], "leaders[0].x0: expected length 2, got 3"),
    ("A0 not square", "leader_dynamics.A0", [[1, 2, 3], [1, 2, 3]], "leader_dynamics.A0: expected a square matrix"),
    (
        "unknown topology in schedule",
        "schedule.segments.1",
        ["G9", 0.05],
        "schedule.segments[1]: unknown topology 'G9'",
    ),
    ("zero dwell", "schedule.segments.0", ["G1", 0.0], "schedule.segments[0]: duration must be > 0 s, got 0.0"),
    ("negative dwell", "schedule.segments.0", ["G1", -1.0], "schedule.segments[0]: duration must be > 0 s, got -1.0"),
    ("dwell shorter than dt", "schedule.segments.0", ["G1", 0.0001], "shorter than dt"),
    (
        "edge to missing agent",
        "topologies.G1.edges.0",
        [0, 17],
        "topologies.G1.edges[0]: edge to agent 17, which does not exist",
    ),
    (
        "edge from missing agent",
        "topologies.G1.edges.0",
        [42, 1],
        "topologies.G1.edges[0]: edge from agent 42, which does not exist",
    ),
    ("edge into a leader", "topologies.G1.edges.0", [1, 0], "edge to agent 0, a leader"),
    ("self loop", "topologies.G1.edges.1", [2, 2], "self-loop on agent 2"),
    ("negative weight", "topologies.G1.edges.1", [1, 2, -1.0], "weight must be > 0"),
    ("edge arity", "topologies.G1.edges.1", [1, 2, 3, 4], "expected [from, to] or [from, to, weight]"),
    ("attack unknown agent", "attacks.0.agent", 12, "attacks[0].agent: no follower with id 12"),
    (
        "attack slope length",
        "attacks.0.signal",
        {"kind": "ramp", "slope": [1, 2, 3]},
        "attacks[0].signal.slope: expected length 2, got 3",
    ),
    ("attack unknown kind", "attacks.0.signal", {"kind": "laser"}, "attacks[0].signal"),
    # attacks are components (issue 20, item 3): the field, and what is wrong with it
    (
        "attack kind not installed",
        "attacks.0.signal",
        {"kind": "laser", "power": 3},
        "attacks[0].signal.kind: unknown kind 'laser' (kinds: ramp, bias, sine, polynomial, random_walk, none, replay, "
        "worst-case",
    ),
    (
        "attack without kind",
        "attacks.1.signal",
        {"slope": [1, 2]},
        "attacks[1].signal.kind: field required (kinds: ramp",
    ),
    (
        "attack module missing",
        "attacks.0.signal",
        {"kind": "no_such_attack_module:Laser"},
        "attacks[0].signal.kind: attack 'no_such_attack_module:Laser' cannot be imported: No module named "
        "'no_such_attack_module'",
    ),
    (
        "attack class missing",
        "attacks.0.signal",
        {"kind": "json:Laser"},
        "attacks[0].signal.kind: attack 'json:Laser': module 'json' has no 'Laser'",
    ),
    (
        "attack not a component",
        "attacks.0.signal",
        {"kind": "json:JSONDecoder"},
        "attacks[0].signal.kind: attack 'json:JSONDecoder' is not an attack (a class deriving "
        "phalanx.core.attack.AttackComponent)",
    ),
    (
        "attack vector in a list",
        "attacks.5.signal",
        {"kind": "polynomial", "coefficients": [[1, 2], [3]]},
        "attacks[5].signal.coefficients[1]: expected length 2, got 1",
    ),
    (
        "attack optional vector",
        "attacks.2.signal",
        {"kind": "sine", "amplitude": [1, 1], "frequency_hz": 0.5, "phase": [0.0]},
        "attacks[2].signal.phase: expected length 2, got 1",
    ),
    (
        "attack bad parameter",
        "attacks.0.signal",
        {"kind": "worst-case", "amplitude": -0.1},
        "attacks[0].signal.amplitude: Input should be greater than 0",
    ),
    (
        "attack unknown parameter",
        "attacks.3.signal",
        {"kind": "worst-case", "amplitude": 0.1, "frequency_hz": 2},
        "attacks[3].signal.frequency_hz: unknown field",
    ),
    (
        "attack rate below 0",
        "attacks.0.signal",
        {"kind": "random_walk", "max_rate": [1, -1]},
        "attacks[0].signal.max_rate: must be >= 0",
    ),
    ("attack stop before start", "attacks.0.stop_s", -1.0, "attacks[0].stop_s: must be after start_s"),
    ("negative dt", "timing.dt", -0.001, "timing.dt: Input should be greater than 0"),
    ("K0 wrong shape", "controller.K0", [[1, 2]], "controller.K0: expected 2x2, got 1x2"),
    (
        "unknown method",
        "controller.method",
        "magic",
        "controller.method: unknown method 'magic' (installed: resilient,",
    ),
    (
        "negative kappa0",
        "controller.K0_design.kappa0",
        -2.0,
        "controller.K0_design.kappa0: Input should be greater than 0",
    ),
]

NOISE = {"std": [0.05, 0.05]}
# sensor noise and detectors (issue 20, item 5): each mutation sets the whole field
SENSING_CASES = [
    ("noise std length", "sensor_noise", {"std": [0.1, 0.1, 0.1]}, "sensor_noise.std: expected length 2, got 3"),
    ("noise std negative", "sensor_noise", {"std": [0.1, -0.1]}, "sensor_noise.std: must be >= 0"),
    ("noise R wrong size", "sensor_noise", {"R": [[1.0]]}, "sensor_noise.R: expected 2x2, got 1x1"),
    (
        "noise R not positive definite",
        "sensor_noise",
        {"R": [[1.0, 2.0], [2.0, 1.0]]},
        "sensor_noise.R: is not positive definite",
    ),
    ("noise R not symmetric", "sensor_noise", {"R": [[1.0, 0.5], [0.0, 1.0]]}, "sensor_noise.R: is not symmetric"),
    (
        "noise std and R",
        "sensor_noise",
        {"std": [1, 1], "R": [[1, 0], [0, 1]]},
        "sensor_noise: give one of 'std' or 'R'",
    ),
    (
        "noise of a missing agent",
        "sensor_noise",
        {"std": [0.1, 0.1], "agents": {"42": {"std": [0.1, 0.1]}}},
        "sensor_noise.agents.42: no follower with id 42",
    ),
    (
        "unknown detector",
        "detector",
        {"kind": "magic"},
        "detector.kind: unknown detector 'magic' (installed: chi2, cusum",
    ),
    (
        "false-alarm rate above 1",
        "detector",
        {"kind": "chi2", "params": {"false_alarm_rate": 1.5}},
        "detector.params.false_alarm_rate: Input should be less than 1",
    ),
    (
        "false-alarm rate of 0",
        "detector",
        {"kind": "chi2", "params": {"false_alarm_rate": 0}},
        "detector.params.false_alarm_rate: Input should be greater than 0",
    ),
    (
        "unknown detector parameter",
        "detector",
        {"kind": "chi2", "params": {"alpha": 0.1}},
        "detector.params.alpha: unknown field",
    ),
    (
        "cusum threshold negative",
        "detector",
        {"kind": "cusum", "params": {"threshold": -1}},
        "detector.params.threshold: Input should be greater than 0",
    ),
    (
        "detector covariance wrong size",
        "detector",
        {"kind": "chi2", "covariance": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
        "detector.covariance: expected 2x2, got 3x3",
    ),
    (
        "detector covariance not positive definite",
        "detector",
        {"kind": "chi2", "covariance": [[0, 0], [0, 1]]},
        "detector.covariance: is not positive definite",
    ),
    (
        "detector negative start",
        "detector",
        {"kind": "chi2", "start_s": -1},
        "detector.start_s: Input should be greater than or equal to 0",
    ),
]


@pytest.mark.parametrize("case_id, path, value, fragment", SENSING_CASES, ids=[c[0] for c in SENSING_CASES])
def test_bad_sensor_noise_or_detector_gives_one_clear_error(tmp_path, capsys, case_id, path, value, fragment):
    data = mutate(path, value)
    if path == "detector":
        data["sensor_noise"] = NOISE
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    rc = main(["design", str(f)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("phalanx: error: ")
    assert str(f) in err
    assert fragment in err, err


def test_a_detector_needs_noise_or_a_covariance(tmp_path, capsys):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(mutate("detector", {"kind": "chi2"})))
    assert main(["simulate", str(f), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "detector: follower 1 has no sensor noise on every output: its innovation covariance is singular" in err


def test_a_detector_on_a_method_without_a_linear_loop_needs_a_covariance(tmp_path, capsys):
    data = mutate("detector", {"kind": "cusum"})
    data["sensor_noise"] = NOISE
    data["controller"]["method"] = "components.broken:NonlinearOnly"
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    assert main(["simulate", str(f), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "detector: method 'components.broken:NonlinearOnly' offers no linear loop" in err
    assert "give detector.covariance" in err


@pytest.mark.parametrize("case_id, path, value, fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_gives_one_clear_error(tmp_path, capsys, case_id, path, value, fragment):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(mutate(path, value)))
    rc = main(["design", str(f)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("phalanx: error: ")
    assert str(f) in err
    assert fragment in err, err


def test_at_least_thirty_malformed_cases():
    assert len(CASES) >= 30


def test_an_attack_module_that_fails_to_import_is_one_line(tmp_path, monkeypatch, capsys):
    """A user's attack module that raises as it imports: one line naming the field, exit 2."""
    (tmp_path / "broken_attack.py").write_text("raise RuntimeError('the laser is not plugged in')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(mutate("attacks.0.signal", {"kind": "broken_attack:Laser"})))
    assert main(["simulate", str(f), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert (
        "attacks[0].signal.kind: attack 'broken_attack:Laser' failed to import: RuntimeError: the laser is not plugged in"
        in err
    )


@pytest.mark.parametrize(
    "signal, method, fragment",
    [
        # found when the attack is prepared for the run (the design, the method in force)
        (
            {"kind": "worst-case", "amplitude": 0.1},
            "paper",
            "attacks[0].signal: a worst-case attack: the sampled loop of agent 1 under method 'paper' is unstable",
        ),
        # what a component returns is checked against the output size
        (
            {"kind": "attack_examples:BadShape"},
            "resilient",
            "attacks[0].signal: attack 'attack_examples:BadShape': value",
        ),
    ],
)
def test_attacks_that_fail_as_the_run_starts_are_one_line(tmp_path, capsys, signal, method, fragment):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(mutate("attacks.0.signal", signal)))
    assert main(["simulate", str(f), "--duration", "0.1", "--method", method]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("phalanx: error: ") and fragment in err, err


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("followers: [\n  - id: 1\n  A: [[1]]\n", "YAML syntax error at line"),
        ("- just\n- a list\n", "a scenario must be a mapping, got list"),
        ("{}", "leader_dynamics: field required"),
    ],
)
def test_yaml_errors(tmp_path, capsys, content, fragment):
    f = tmp_path / "bad.yaml"
    f.write_text(content)
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err
    assert fragment in err, err


def test_json_syntax_error(tmp_path, capsys):
    f = tmp_path / "bad.json"
    f.write_text('{"followers": [1, 2,,]}')
    assert main(["simulate", str(f)]) == 2
    assert "JSON syntax error at line 1" in capsys.readouterr().err


def test_unknown_preset_and_missing_and_unreadable_file(tmp_path, capsys):
    assert main(["design", "paper-case7"]) == 2
    assert "paper-case7: unknown preset" in capsys.readouterr().err
    assert main(["design", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml: no such file" in capsys.readouterr().err
    d = tmp_path / "dir.yaml"
    d.mkdir()
    assert main(["design", str(d)]) == 2
    assert "cannot read file" in capsys.readouterr().err


def test_bad_cli_values(capsys):
    assert main(["simulate", "paper-case1", "--duration", "-3"]) == 2
    assert "--duration must be a positive number" in capsys.readouterr().err
    assert main(["simulate", "paper-case1", "--dt", "nan"]) == 2


def test_no_traceback_from_a_real_process(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(mutate("followers.3.A", [[1, 2], [3, 4], [5, 6]])))
    p = subprocess.run([sys.executable, "-m", "phalanx", "design", str(f)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert "followers[3].A: expected a square matrix, got 3x2" in p.stderr
    assert p.stdout == ""


def test_the_committed_json_schema_is_the_current_one():
    """docs/scenario.schema.json (linked from the README) is what `phalanx schema` prints."""
    import json
    from pathlib import Path

    from phalanx.core.method import scenario_schema
    from phalanx.core.scenario import METHODS

    committed = json.loads((Path(__file__).resolve().parents[1] / "docs" / "scenario.schema.json").read_text())
    assert committed == json.loads(json.dumps(scenario_schema(list(METHODS)))), (
        "run: phalanx schema > docs/scenario.schema.json"
    )


def test_native_agents_refuse_sensor_noise_and_detectors(tmp_path, capsys):
    """The native agent executes the design file's per-tick law: it adds no noise and runs no
    detector, so `up --native agents` says so before anything starts."""
    data = mutate("detector", {"kind": "chi2"})
    data["sensor_noise"] = NOISE
    f = tmp_path / "noisy.json"
    f.write_text(json.dumps(data))
    assert main(["up", str(f), "--native", "agents", "--duration", "1", "--no-dashboard", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "--native agents: the native agent adds no sensor noise and runs no detector" in err
