"""The sweep's engines give one table (issue 14): a local process pool and a local Ray (2 CPUs,
started by the test) on ~20 runs; each row equals a separate `phalanx simulate` of its resolved
scenario; `--runner lockstep` (the real processes) equals the reference runner."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from phalanx.cli.main import main
from phalanx.core.simulate import fit_rate

SWEEP = """
base: paper-case1
methods: [resilient, standard]
duration_s: 3
grid:
  attacks.*.signal.slope: [[0.1, 0.2], [0.3, 0.6], [0.5, 1.0], [1.0, 2.0], [2.0, 4.0]]
  attacks.0.start_s: [0.0, 1.2345]
"""


@pytest.fixture(scope="module")
def local_and_ray(tmp_path_factory):
    pytest.importorskip("ray")
    tmp = tmp_path_factory.mktemp("engines")
    f = tmp / "engines.yaml"
    f.write_text(SWEEP)
    assert main(["sweep", str(f), "--out", str(tmp / "local"), "--engine", "local", "--workers", "2", "--quiet"]) == 0
    assert main(["sweep", str(f), "--out", str(tmp / "ray"), "--engine", "ray", "--workers", "2", "--quiet"]) == 0
    return tmp


def test_local_and_ray_give_the_same_table(local_and_ray):
    a = pq.read_table(local_and_ray / "local" / "results.parquet")
    b = pq.read_table(local_and_ray / "ray" / "results.parquet")
    assert a.num_rows == 20
    assert a.equals(b)
    assert (local_and_ray / "local" / "results.csv").read_bytes() == (
        local_and_ray / "ray" / "results.csv"
    ).read_bytes()
    cols = a.column_names
    assert cols[:4] == ["attacks.*.signal.slope", "attacks.0.start_s", "method", "run_hash"]
    assert {
        "E_final",
        "E_max",
        "rate",
        "rate_from_s",
        "rate_to_s",
        "estimator_error_final",
        "diverged",
        "certificate_holds",
        "eta",
        "sampled_data_holds",
    } <= set(cols)


def test_every_row_equals_a_separate_phalanx_simulate(local_and_ray, tmp_path, capsys):
    root = local_and_ray / "local"
    rows = pq.read_table(root / "results.parquet").to_pylist()
    for r in rows:
        rec = json.loads((root / "runs" / f"{r['run_hash']}.json").read_text())
        scen = tmp_path / f"{r['run_hash']}.json"
        scen.write_text(json.dumps(rec["scenario"]))
        out = tmp_path / f"{r['run_hash']}.out.json"
        assert main(["simulate", str(scen), "--method", r["method"], "--json", str(out), "--quiet"]) == 0
        j = json.loads(out.read_text())
        E = [math.nan if v is None else v for v in j["E"]]
        est = [math.nan if v is None else v for v in j["estimator_error"]]
        assert r["E_final"] == pytest.approx(E[-1], rel=1e-12, abs=0)
        assert r["E_max"] == pytest.approx(max(E), rel=1e-12, abs=0)
        assert r["E_initial"] == pytest.approx(E[0], rel=1e-12, abs=0)
        assert r["estimator_error_final"] == pytest.approx(est[-1], rel=1e-12, abs=0)
        import numpy as np

        t = np.array(j["times"])
        assert r["rate"] == pytest.approx(fit_rate(t, np.array(E), 0.75, 3.0), rel=1e-9, abs=1e-12)
        assert r["diverged_at_s"] is None and j["diverged_at"] is None
        # the parameters as written are what the resolved scenario carries
        assert [a["signal"]["slope"] for a in rec["scenario"]["attacks"]] == [r["attacks.*.signal.slope"]] * 6
        assert rec["scenario"]["attacks"][0]["start_s"] == r["attacks.0.start_s"]
    capsys.readouterr()
    std = [r for r in rows if r["method"] == "standard" and r["attacks.0.start_s"] == 0.0]
    # the standard method's error grows with the slope, the resilient one's does not reach it
    finals = [r["E_final"] for r in sorted(std, key=lambda r: r["attacks.*.signal.slope"][0])]
    assert finals == sorted(finals)


@pytest.mark.processes
def test_lockstep_runner_equals_the_reference_runner(tmp_path):
    f = tmp_path / "lock.yaml"
    f.write_text(
        "base: paper-case1\nmethods: [resilient]\nduration_s: 0.5\n"
        "grid: {attacks.*.signal.slope: [[0.2, 0.4], [1.0, 2.0]]}\n"
    )
    assert main(["sweep", str(f), "--out", str(tmp_path / "ref"), "--quiet", "--workers", "1"]) == 0
    assert main(["sweep", str(f), "--out", str(tmp_path / "lock"), "--runner", "lockstep", "--quiet"]) == 0
    ref = pq.read_table(tmp_path / "ref" / "results.parquet").to_pylist()
    lock = pq.read_table(tmp_path / "lock" / "results.parquet").to_pylist()
    assert len(ref) == len(lock) == 2
    for a, b in zip(ref, lock, strict=True):
        assert a["run_hash"] != b["run_hash"]  # a run's key includes its runner
        for k in ("E_initial", "E_final", "E_max", "estimator_error_final", "attack_error_final"):
            assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k
        assert a["certificate_holds"] == b["certificate_holds"]
    assert Path(tmp_path / "lock" / "runs").is_dir()
