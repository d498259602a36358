"""Components from outside Phalanx: the example package (examples/my-controller, installed by
scripts/setup.sh --dev) runs through simulate, design, sweep and a lockstep swarm as a built-in
does; broken components are one line naming the field, exit 2, nothing run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from phalanx.core import components
from phalanx.core.design import design
from phalanx.core.method import agent_systems
from phalanx.core.scenario import load_scenario, scenario_from_dict
from phalanx.core.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my-controller"
SCENARIO = EXAMPLE / "scenario.yaml"
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))


def _phalanx(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, timeout=timeout, env=ENV, cwd=ROOT
    )


def test_the_example_package_is_found_by_its_entry_point():
    entry = components.available("methods").get("pi-formation")
    assert entry is not None, "examples/my-controller is not installed (scripts/setup.sh --dev installs it)"
    assert entry.target == "my_controller.pi:PIFormation" and entry.origin.startswith("phalanx-example-pi ")
    r = _phalanx("components", "methods", "--json")
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout)["methods"]["pi-formation"]
    assert row["params"] == "integrate_output, integral_pole" and "error" not in row


@pytest.fixture(scope="module")
def pi_design():
    return design(load_scenario(SCENARIO))


def test_its_design_step_places_the_poles_it_was_asked_for(pi_design):
    """The PI law's own design (pole placement on the plant augmented with the integrator) ran once
    and travels in the design: eig of [[A + B K1', B K_I], [c C, 0]] are the agent's closed-loop
    poles plus the integral pole, computed here independently of Phalanx."""
    for a in pi_design.agents:
        g = pi_design.method_gains["pi-formation"][a.id]
        c = g["c"]
        M = np.block([[a.A + a.B @ g["K1"], a.B @ g["KI"]], [c @ a.C, np.zeros((1, 1))]])
        got = np.sort_complex(np.linalg.eigvals(M))
        want = np.sort_complex(np.concatenate([a.closed_loop_poles, [-0.6]]).astype(complex))
        assert np.allclose(got, want, atol=1e-3), (a.id, got, want)  # (distinct-pole nudge: 1e-3)


def test_it_simulates_converges_and_is_not_the_default_method(pi_design):
    r = simulate(pi_design, duration_s=30.0)
    ref = simulate(design(load_scenario("paper-case1")), duration_s=30.0)
    assert r.method == "pi-formation" and r.extra["stepper"] == "events"
    assert r.E_at(30) < 0.1 * r.E_at(5)  # converges under the paper's ramp attacks
    assert abs(r.E_at(5) / ref.E_at(5) - 1) > 1e-3  # a different formation law
    # and its integrator state is there: the ticks stepper (an agent's) gives the same numbers
    t = simulate(pi_design, duration_s=2.0, stepper="ticks")
    e = simulate(pi_design, duration_s=2.0, stepper="events")
    assert np.max(np.abs(t.E - e.E) / np.maximum(1.0, np.abs(e.E))) < 1e-9


def test_its_sampled_certificate_is_the_loop_that_runs(pi_design):
    """The certificate derives its loop from the declared blocks: stable at dt, and the spectral
    radius equals the one-tick map of the simulator's own step on the agent's own states."""
    sd = pi_design.certificate["sampled_data"]["methods"]["pi-formation"]
    assert sd["stable"] is True and sd["max_stable_dt"] > 0.01
    assert set(pi_design.certificate["attack_response"]["pi-formation"]) == {str(i) for i in range(1, 7)}
    from phalanx.core.sampled import error_loops, hold_map, spectral_radius

    rho = max(
        float(spectral_radius(hold_map(lp.F, lp.J, lp.Cy, 0.001)[0]).max())
        for lp in error_loops(agent_systems(pi_design, "pi-formation"), "pi-formation")
    )
    assert rho == pytest.approx(max(v["spectral_radius"] for v in sd["agents"].values()), rel=1e-12)
    r = _phalanx("design", str(SCENARIO))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pi-formation" in r.stdout and "Sampled-data loop" in r.stdout


def test_a_sweep_runs_it_beside_a_builtin(tmp_path):
    r = _phalanx("sweep", str(EXAMPLE / "sweep.yaml"), "--out", str(tmp_path / "runs"), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    import csv

    rows = list(csv.DictReader(open(tmp_path / "runs" / "results.csv")))
    assert len(rows) == 12 and {row["method"] for row in rows} == {"pi-formation", "resilient"}
    pi = [row for row in rows if row["method"] == "pi-formation"]
    # the integrator pole is a parameter of the sweep, and it changes the result
    finals = {
        row["controller.params.integral_pole"]: float(row["E_final"])
        for row in pi
        if "0.1" in row["attacks.*.signal.slope"]
    }
    assert len(finals) == 3 and len(set(round(v, 9) for v in finals.values())) == 3, finals


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_lockstep_swarm_of_it_equals_simulate(tmp_path):
    out = tmp_path / "pi.json"
    r = _phalanx(
        "up",
        str(SCENARIO),
        "--mode",
        "lockstep",
        "--duration",
        "1",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        f"pi{os.getpid()}",
        timeout=380,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    b = simulate(design(load_scenario(SCENARIO)), duration_s=1.0, sample_s=0.01).to_json()
    assert a["method"] == "pi-formation" and a["times"] == b["times"]
    for k in ("E", "estimator_error"):
        x, y = np.array(a[k], float), np.array(b[k], float)
        assert np.all(np.isfinite(x)), k
        assert np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y))) < 1e-9, (k, np.max(np.abs(x - y)))


# ---- bad components: one line naming the field, exit 2, nothing run ---------------------------


def _scenario_with(tmp_path: Path, method: str, params: dict | None = None) -> Path:
    data = yaml.safe_load(SCENARIO.read_text())
    data["controller"]["method"] = method
    data["controller"]["params"] = params or {}
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    return f


BAD = [
    ("unknown name", "magic", None, "controller.method: unknown method 'magic' (installed: resilient, paper,"),
    (
        "module missing",
        "no_such_module_xyz:Thing",
        None,
        "controller.method: method 'no_such_module_xyz:Thing' cannot be imported: No module named 'no_such_module_xyz'",
    ),
    (
        "import error",
        "components.fails_on_import:X",
        None,
        "failed to import: RuntimeError: this module is broken on purpose",
    ),
    (
        "not a method",
        "components.broken:NotAMethod",
        None,
        "is not a method (a class deriving phalanx.core.method.Method)",
    ),
    (
        "missing block",
        "components.broken:NoZeta",
        None,
        "controller.method: method 'components.broken:NoZeta', agent 1: no block 'zeta' (blocks: x, h)",
    ),
    (
        "wrong shapes",
        "components.broken:WrongJ",
        None,
        "controller.method: method 'components.broken:WrongJ', agent 1: J is 6x1, expected 6x2 (nz = 6, p = 2)",
    ),
    (
        "bad parameters",
        "pi-formation",
        {"integral_pole": 0.5},
        "controller.params.integral_pole: Input should be less than 0",
    ),
    ("unknown parameter", "pi-formation", {"integral_poles": -1}, "controller.params.integral_poles: unknown field"),
]


@pytest.mark.parametrize("case,method,params,words", BAD, ids=[b[0] for b in BAD])
def test_a_bad_component_is_one_line_exit_2(tmp_path, case, method, params, words):
    f = _scenario_with(tmp_path, method, params)
    out = tmp_path / "never.json"
    r = _phalanx("simulate", str(f), "--duration", "0.1", "--json", str(out))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert words in lines[0], lines[0]
    assert not out.exists()  # nothing ran


def test_a_nonlinear_method_runs_but_is_not_certified(tmp_path):
    f = _scenario_with(tmp_path, "components.broken:NonlinearOnly")
    r = _phalanx("design", str(f))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "phalanx: error: method 'components.broken:NonlinearOnly' is nonlinear: not certified "
        "(it declares no linear part; see `phalanx components`)"
    ], r.stderr
    sc = scenario_from_dict(yaml.safe_load(f.read_text()))
    d = design(sc)
    assert "components.broken:NonlinearOnly" not in d.certificate["sampled_data"]["methods"]
    assert any("nonlinear: not certified" in n for n in d.certificate["notes"])
    res = simulate(d, duration_s=0.05)  # it runs (RK4 stages, the ticks stepper)
    assert res.extra["stepper"] == "ticks" and np.all(np.isfinite(res.E))
