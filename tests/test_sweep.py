"""Sweeps (issue 14): the file, its validation, the plan, the metrics, resuming after a SIGKILL,
and the pictures. Engines against each other and against `phalanx simulate`: test_sweep_engines.py."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from phalanx.cli.main import main
from phalanx.core.design import design
from phalanx.core.scenario import load_scenario
from phalanx.core.sweep import (
    certificate_columns,
    design_key,
    load_sweep,
    plan_sweep,
    run_hash,
    series_metrics,
)
from phalanx.core.sweep_plots import Axis, _boundary

ROOT = Path(__file__).resolve().parent.parent


def write(tmp_path: Path, text: str, name: str = "sweep.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ("grid: {timing.dtt: [0.001]}", r"grid\.timing\.dtt\[0\] = 0\.001: timing\.dtt: unknown field"),
    (
        "grid: {attacks.9.signal.slope: [[1, 1]]}",
        r"grid\.attacks\.9\.signal\.slope\[0\] = \[1,1\]: 'attacks' has 6 entries, no index 9",
    ),
    (
        'grid: {timing.dt: [0.001, "fast"]}',
        r'grid\.timing\.dt\[1\] = "fast": timing\.dt: Input should be a valid number',
    ),
    ("grid: {attacks.0.signal.slope: [[0.1, 0.2, 0.3]]}", r"attacks\[0\]\.signal\.slope: expected length 2, got 3"),
    ("grid: {timing.dt: []}", r"grid\.timing\.dt: is empty \(give at least one value\)"),
    ("grid: {}", r"grid: is empty"),
    ("grid: {timing.dt: 0.001}", r"grid\.timing\.dt: expected a list of values, got 0\.001"),
    ("grid: {schedule.generate.pi: [0.01]}", r"'schedule\.generate' is null in the base scenario"),
    ("grid: {timing.dt: [0.1]}", r"schedule\.segments\[1\]: duration 0\.05 s is shorter than dt = 0\.1 s"),
    (
        "random: {n: 3, params: {timing.dt: {uniform: [0.002, 0.001]}}}",
        r"random\.params\.timing\.dt: uniform: high 0\.001 is below low 0\.002",
    ),
    (
        "random: {n: 3, params: {timing.dt: {uniform: [0.001, 0.002], normal: [0, 1]}}}",
        r"random\.params\.timing\.dt: give exactly one of",
    ),
    ("random: {n: 0, params: {seed: {randint: [0, 9]}}}", r"random\.n: Input should be greater than or equal to 1"),
    ("gird: {timing.dt: [0.001]}", r"gird: unknown field"),
]


@pytest.mark.parametrize("extra,message", BAD, ids=[b[1][:40] for b in BAD])
def test_a_bad_sweep_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, extra, message):
    f = write(tmp_path, f"base: paper-case1\nmethods: [resilient]\nduration_s: 1\n{extra}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"phalanx: error: {f}: "), err
    assert re.search(message, err[0]), err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "base: paper-case1\nmethods: [resilient, magic]\n",
            r"methods\[1\]: unknown method 'magic' \(installed: resilient, paper",
        ),
        ("base: paper-case1\nmethods: [resilient, resilient]\n", r"methods\[1\]: 'resilient' is listed twice"),
        ("base: paper-case1\nmethods: []\n", r"methods: List should have at least 1 item"),
        ("base: no-such-preset\nmethods: [resilient]\n", r"base: no-such-preset: unknown preset"),
        ("base: paper-case1\nmethods: [resilient\n", r"YAML syntax error"),
        ("- just a list\n", r"a sweep must be a mapping, got list"),
    ],
)
def test_bad_methods_base_and_syntax(tmp_path, capsys, text, message):
    f = write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not out.exists()


def test_bad_options(tmp_path, capsys):
    f = write(tmp_path, "base: paper-case1\nmethods: [resilient]\n")
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--address", "127.0.0.1:6379"]) == 2
    (tmp_path / "file").write_text("x")
    assert main(["sweep", str(f), "--out", str(tmp_path / "file")]) == 2
    errs = capsys.readouterr().err.strip().splitlines()
    assert errs == [
        "phalanx: error: --workers must be >= 1, got 0",
        "phalanx: error: --address needs --engine ray",
        f"phalanx: error: --out {tmp_path / 'file'}: exists and is not a directory",
    ]
    assert not (tmp_path / "o").exists()


def test_a_design_error_names_the_point_before_anything_is_written(tmp_path, capsys):
    # an internal-model degree the 3-state agents cannot observe is a design error, not a run
    f = write(
        tmp_path, "base: paper-case1\nmethods: [resilient]\nduration_s: 1\nset: {followers.0.A: [[0, 1], [0, -1]]}\n"
    )
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--quiet", "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{f}: point base: agent 1:" in err[0], err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# The plan


def test_plan_order_wildcards_random_draws_and_keys(tmp_path):
    text = """
base: paper-case1
methods: [resilient, standard]
duration_s: 3
set: {controller.K0: null}
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.5, 1.0]]
  timing.dt: [0.001, 0.002]
random:
  n: 3
  seed: 7
  params:
    attacks.0.start_s: {uniform: [0.0, 1.0]}
    seed: {randint: [0, 9]}
"""
    plan = plan_sweep(load_sweep(write(tmp_path, text)))
    assert plan.param_names == ("attacks.*.signal.slope", "timing.dt", "attacks.0.start_s", "seed")
    assert len(plan.runs) == 2 * 2 * 3 * 2 and plan.n_points == 12
    r0 = plan.runs[0]
    assert (r0.params["attacks.*.signal.slope"], r0.params["timing.dt"], r0.method) == ([0.1, 0.2], 0.001, "resilient")
    assert plan.runs[1].method == "standard" and plan.runs[1].params == r0.params
    assert plan.runs[2].params["attacks.0.start_s"] != r0.params["attacks.0.start_s"]  # next draw
    assert plan.runs[6].params["timing.dt"] == 0.002  # the last grid axis varies fastest
    sc = r0.scenario
    assert [a.signal.slope for a in sc.attacks] == [[0.1, 0.2]] * 6  # '*' set every attack
    assert sc.attacks[0].start_s == r0.params["attacks.0.start_s"] and sc.attacks[1].start_s == 0.0
    assert sc.timing.duration_s == 3 and sc.controller.K0 is None
    # the draws are the seed's: numpy's default_rng(7), in the order the parameters are written
    rng = np.random.default_rng(7)
    want = rng.uniform(0.0, 1.0, size=3)
    assert [plan.runs[2 * j].params["attacks.0.start_s"] for j in range(3)] == pytest.approx(want.tolist(), abs=0)
    assert plan_sweep(load_sweep(write(tmp_path, text))).runs == plan.runs  # deterministic
    # keys: every run its own hash; one design per dt (attacks and netem's seed are not design inputs)
    assert len({r.run_hash for r in plan.runs}) == len(plan.runs)
    assert len(plan.designs) == 2
    assert {design_key(r.scenario) for r in plan.runs if r.params["timing.dt"] == 0.001} == {r0.design_key}
    assert run_hash(sc, "resilient", "reference") == r0.run_hash
    assert run_hash(sc, "resilient", "lockstep") != r0.run_hash
    moved = sc.model_copy(update={"timing": sc.timing.model_copy(update={"sample_s": 0.02})})
    assert run_hash(moved, "resilient", "reference") != r0.run_hash


def test_base_path_is_relative_to_the_sweep_file(tmp_path):
    (tmp_path / "sub").mkdir()
    sc = load_scenario("paper-case1")
    (tmp_path / "sub" / "mine.json").write_text(json.dumps(sc.model_dump(mode="json") | {"name": "mine"}))
    f = write(tmp_path / "sub", "base: mine.json\nmethods: [resilient]\ngrid: {timing.dt: [0.001]}\n")
    plan = plan_sweep(load_sweep(f))
    assert plan.runs[0].scenario.name == "mine"


# --------------------------------------------------------------------------------------------
# Metrics and the certificate's columns


def test_series_metrics_classify_what_was_measured():
    t = np.linspace(0, 20, 2001)
    conv = series_metrics(t, 5 * np.exp(-0.2 * t), 2 * np.exp(-0.1 * t), 1e-3, None)
    assert conv["outcome"] == "converges" and not conv["diverged"]
    assert conv["rate"] == pytest.approx(0.2, rel=1e-9) and conv["estimator_rate"] == pytest.approx(0.1, rel=1e-9)
    assert (conv["rate_from_s"], conv["rate_to_s"]) == (5.0, 20.0)
    assert conv["E_final"] == pytest.approx(5 * math.exp(-4)) and conv["E_max"] == 5.0
    bounded = series_metrics(t, 2 + 0.1 * np.sin(t), 0 * t + 1, 0.5, None)
    assert bounded["outcome"] == "bounded" and not bounded["diverged"]
    grows = series_metrics(t, 1 + 0.5 * t, 0 * t + 1, 0.5, None)
    assert grows["outcome"] == "diverged" and grows["diverged"] and grows["rate"] < 0
    E = np.where(t < 7, np.exp(t), np.nan)
    blew = series_metrics(t, E, E, math.nan, 7.0)
    assert blew["outcome"] == "blew up" and blew["blew_up"] and blew["diverged"]
    assert blew["E_final"] == math.inf and blew["diverged_at_s"] == 7.0


def test_certificate_columns_follow_the_design(case1, case1_design):
    printed = certificate_columns(case1_design.to_json()["certificate"])
    assert (
        printed["certificate_holds"] is False and printed["lmi_ok"] is False and "lmi" in printed["certificate_fails"]
    )
    designed = design(case1.model_copy(update={"controller": case1.controller.model_copy(update={"K0": None})}))
    c = certificate_columns(designed.to_json()["certificate"])
    cert = designed.certificate
    assert c["certificate_holds"] is True and c["certificate_fails"] == ""
    assert c["pi_ok"] and c["disconnected_share"] == pytest.approx(cert["disconnected_share"])
    assert c["pi_max"] == pytest.approx(cert["alpha"] / cert["beta"])
    assert (c["kappa0_lo"], c["kappa0_hi"]) == pytest.approx(tuple(cert["kappa0_range"]))
    assert c["paper_compensation_certified"] is False  # every Case 1 agent has a zero at +1
    # the sampled-data verdict is read when the design reports one, without knowing its insides
    sd = certificate_columns({**cert, "sampled_data": {"holds": False, "dt_max": 0.01}})
    assert sd["sampled_data_holds"] is False and json.loads(sd["sampled_data"])["dt_max"] == 0.01
    assert c["sampled_data_holds"] is (cert.get("sampled_data") or {}).get("holds")
    per = {"holds": True, "methods": {"paper": {"stable": False}, "standard": {"holds": True}}}
    assert certificate_columns({**cert, "sampled_data": per}, "paper")["sampled_data_holds"] is False
    assert certificate_columns({**cert, "sampled_data": per}, "standard")["sampled_data_holds"] is True
    assert certificate_columns({**cert, "sampled_data": per}, "resilient")["sampled_data_holds"] is True
    assert certificate_columns({k: v for k, v in cert.items() if k != "sampled_data"})["sampled_data_holds"] is None


# --------------------------------------------------------------------------------------------
# Resuming


SLOW_ENOUGH = """
base: paper-case1
methods: [resilient, no-compensation]
duration_s: 20
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.3, 0.6], [0.5, 1.0], [1.0, 2.0]]
  attacks.*.start_s: [0.0, 0.5, 1.0, 1.5, 2.0]
  attacks.0.stop_s: [15.0, 16.0, 17.0, 18.0, 19.0]
"""


def _sweep_cmd(f: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "phalanx.cli.main", "sweep", str(f), "--out", str(out), "--workers", "1"]


def test_a_sigkilled_sweep_resumes_without_recomputing_and_equals_an_uninterrupted_one(tmp_path):
    f = write(tmp_path, SLOW_ENOUGH)
    total = 4 * 5 * 5 * 2
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _sweep_cmd(f, killed), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    runs = killed / "runs"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(runs.glob("*.json"))) < 15 and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-sweep
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    assert 15 <= len(before) < total, len(before)
    assert not (killed / "results.parquet").exists()
    for p in runs.glob("*.json"):  # every file there is whole
        assert json.loads(p.read_text())["run_hash"] == p.stem

    again = subprocess.run(_sweep_cmd(f, killed), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    m = re.search(r"(\d+) runs \((\d+) computed, (\d+) already done\)", again.stderr)
    assert m and (int(m[1]), int(m[2]), int(m[3])) == (total, total - len(before), len(before)), again.stderr
    for name, mtime in before.items():  # not recomputed, not rewritten
        assert (runs / name).stat().st_mtime_ns == mtime
    whole = tmp_path / "whole"
    once = subprocess.run(_sweep_cmd(f, whole), capture_output=True, text=True, timeout=300)
    assert once.returncode == 0, once.stderr
    assert pq.read_table(killed / "results.parquet").equals(pq.read_table(whole / "results.parquet"))
    assert (killed / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()
    # a third start has nothing to do
    third = subprocess.run(_sweep_cmd(f, killed), capture_output=True, text=True, timeout=300)
    assert f"({0} computed, {total} already done)" in third.stderr


# --------------------------------------------------------------------------------------------
# Pictures


def test_boundary_is_drawn_on_the_edges_where_the_verdict_switches():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    holds = np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    fig, ax = plt.subplots()
    assert _boundary(ax, holds, {"color": "k"}, "x")
    segs = sorted((tuple(ln.get_xdata()), tuple(ln.get_ydata())) for ln in ax.lines)
    plt.close(fig)
    # row 0 switches between columns 1|2, row 1 between 0|1; column 1 switches between rows 0|1
    assert segs == sorted([((1.5, 1.5), (-0.5, 0.5)), ((0.5, 0.5), (0.5, 1.5)), ((0.5, 1.5), (0.5, 0.5))])
    ax2 = Axis("x", [0.3, 0.1, 0.2, 0.1])
    assert ax2.labels == ["0.1", "0.2", "0.3"] and ax2.cell(0.2) == 1
    many = Axis("y", list(np.linspace(0, 1, 50)))
    assert many.binned and len(many) == 12 and many.cell(1.0) == 11 and many.cell(0.0) == 0


def test_sweep_with_plots_and_report(tmp_path, capsys):
    text = """
base: paper-case1
methods: [resilient, standard]
duration_s: 10
set: {controller.K0: null, schedule.segments: null, schedule.generate: {topologies: [G1, G2, G3], tau_a: 1.0, pi: 0.03}}
grid:
  schedule.generate.pi: [0.0, 0.03, 0.1]
  controller.K0_design.kappa0: [1.2, 2.0, 2.4]
"""
    f = write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--plots", "--quiet", "--workers", "2"]) == 0
    plots = out / "plots"
    names = {p.name for p in plots.iterdir()}
    assert {
        "heatmap_resilient__schedule_generate_pi__controller_K0_design_kappa0.png",
        "heatmap_standard__schedule_generate_pi__controller_K0_design_kappa0.png",
        "summary.png",
        "summary.md",
    } <= names
    for p in plots.glob("*.png"):
        assert p.stat().st_size > 10_000
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 18
    # the certificate's verdict varies over this map: π past π_max and κ0 outside its interval fail
    byk = {(r["schedule.generate.pi"], r["controller.K0_design.kappa0"]): r for r in rows if r["method"] == "resilient"}
    assert byk[(0.03, 2.0)]["certificate_holds"] and not byk[(0.1, 2.0)]["pi_ok"] and not byk[(0.03, 1.2)]["kappa0_ok"]
    assert byk[(0.0, 2.4)]["kappa0_ok"]  # no disconnected graph: no upper bound on κ0
    md = (plots / "summary.md").read_text()
    assert "standard" in md and "no attack estimator" in md
    capsys.readouterr()
    assert main(["sweep-report", str(out)]) == 0
    said = capsys.readouterr().out
    assert "resilient vs the certificate" in said and "standard:" in said
    assert main(["sweep-report", str(tmp_path / "nothing")]) == 2


def test_a_sweep_over_dt_longer_than_sample_s_samples_every_tick(tmp_path, capsys):
    """One rule for the sample grid (scenario.sample_every): a grid point with dt > sample_s runs
    on every tick instead of failing the scenario's validation."""
    f = write(tmp_path, "base: paper-case1\nmethods: [resilient]\nduration_s: 1\ngrid: {timing.dt: [0.05]}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--quiet", "--workers", "1"]) == 0, capsys.readouterr().err
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 1 and rows[0]["timing.dt"] == 0.05, rows
