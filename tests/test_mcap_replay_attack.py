"""The replay attack: agent i's sensor stream replaced by one recorded in an MCAP file.

The replay signal ``{"kind": "replay", "file", "source_agent", "offset_s", "loop"}`` is a scenario attack
(modelled by ``phalanx simulate``, loaded by the adversary at start) and a run-time one: the
adversary's :class:`~adversary.logic.AttackBook` takes it by REST/queryable ``start``.
y^a_i = y_recorded − y_i, so y^c_i = y_recorded.
The closed-loop test records a nominal (attack-free) Case 1 run's sensors, replays agent 1's
stream 1.5 s late into the same swarm with the reference simulator's step functions, and shows
what each method does against it.
"""

from __future__ import annotations

import numpy as np
import pytest

from adversary.logic import AttackBook
from phalanx.core import mcapio, wire
from phalanx.core.design import design
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.metrics import swarm_metrics as metrics
from phalanx.core.scenario import load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate

T0_NS = 1_790_000_000_000_000_000
DURATION = 3.0


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    """(design, recording path, SimResult) of Case 1 without attacks, every tick's y recorded."""
    sc = load_scenario("paper-case1")
    sc = sc.model_copy(update={"attacks": [], "timing": sc.timing.model_copy(update={"duration_s": DURATION})})
    d = design(sc)
    res = simulate(d, "resilient", duration_s=DURATION, sample_s=sc.timing.dt)
    path = tmp_path_factory.mktemp("replay-attack") / "nominal.mcap"
    w = mcapio.RecordingWriter(path)
    for k, t in enumerate(res.times):
        for n, i in enumerate(res.ids):
            msg = wire.SensorMsg(agent=i, tick=k, t=float(t), y=res.y[n, k].tolist())
            w.write(wire.sensor_key("nominal", i), wire.encode(msg), T0_NS + k * 1_000_000)
    w.finish()
    return d, path, res


def test_replay_attack_substitutes_the_recorded_stream(nominal):
    d, path, res = nominal
    book = AttackBook(d.scenario, 2)
    reply = book.command(
        wire.AdversaryCommand(
            op="start",
            attack=wire.AttackSpec(
                agents=[1],
                signal={"kind": "replay", "file": str(path), "source_agent": 2, "offset_s": 0.5},
                start_s=1.0,
            ),
        ),
        0.0,
    )
    assert reply.ok, reply.error
    y_now = np.array([0.3, -0.7])
    for t in (1.0, 1.25, 2.9):
        k = int(round((t - 1.0 + 0.5) / d.scenario.timing.dt))
        yc = y_now + book.value(1, t, y_now)
        np.testing.assert_allclose(yc, res.y[1, k % res.times.size])  # y^c_1 = agent 2's recorded y
    np.testing.assert_allclose(book.value(1, 0.5, y_now), 0.0)  # not yet started
    assert book.active_ids(1, 1.5) == reply.data["ids"]
    listed = book.listing(1.5)["attacks"][0]
    assert listed["signal"]["kind"] == "replay" and listed["active"]
    book.stop(reply.data["ids"][0], 2.0)
    np.testing.assert_allclose(book.value(1, 2.5, y_now), 0.0)


def test_replay_attack_bad_inputs_name_the_problem(nominal, tmp_path):
    d, path, _ = nominal
    book = AttackBook(d.scenario, 2)

    def start(signal, agents=(1,)):
        return book.command(
            wire.AdversaryCommand(op="start", attack=wire.AttackSpec(agents=list(agents), signal=signal)), 0.0
        )

    r = start({"kind": "replay", "file": str(tmp_path / "none.mcap")})
    assert not r.ok and "none.mcap: cannot open" in r.error
    r = start({"kind": "replay", "file": str(path), "source_agent": 99})
    assert not r.ok and "no sensor stream of agent 99" in r.error
    r = start({"kind": "replay", "file": str(path), "offset_s": -1})
    assert not r.ok and r.error.startswith("attack.signal.offset_s")
    r = start({"kind": "replay", "file": str(path)}, agents=(42,))
    assert not r.ok and "agent 42 is not a follower" in r.error
    r = start({"kind": "replay"})
    assert not r.ok and r.error.startswith("attack.signal.file")


def closed_loop(d, method: str, book: AttackBook | None, duration_s: float) -> dict[str, np.ndarray]:
    """The reference simulator's loop (phalanx.core.simulate) with y^c from an AttackBook."""
    sc = d.scenario
    dt = sc.timing.dt
    n_ticks = int(round(duration_s / dt))
    sched = build_schedule(sc, duration_s)
    seg = sched.topology_per_tick(n_ticks + 1)
    swarm = Swarm(d, method, dt=dt)
    ids = swarm.ids
    gammas, C0 = sc.gammas(), swarm.C0
    exo = LeaderExosystem(swarm.A0, C0, dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    W = {n: d.graphs[n].adjacency for n in sched.names}
    Bl = {n: d.graphs[n].leader_adjacency for n in sched.names}
    D = {n: d.graphs[n].in_degree for n in sched.names}
    z = swarm.z0.copy()
    N = len(ids)
    err = np.zeros((n_ticks + 1, N))
    ya1 = np.zeros((n_ticks + 1, 2))
    yah1 = np.zeros((n_ticks + 1, 2))
    for k in range(n_ticks + 1):
        t = k * dt
        name = sched.names[seg[k]]
        y = swarm.output(z)
        e, _, _, _ = metrics(y, swarm.formation_output(z), xl, swarm.zeta(z), gammas, C0)
        err[k] = np.linalg.norm(e, axis=1)
        ya = np.zeros_like(y)
        if book is not None:
            ya = np.stack([book.value(i, t, y[n]) for n, i in enumerate(ids)])
        ya1[k], yah1[k] = ya[0], swarm.attack_estimate(z)[0]
        if k == n_ticks:
            break
        z = swarm.step(t, z, y + ya, W[name] @ swarm.zeta(z) + Bl[name] @ xl, D[name])
        xl = exo.step(xl)
    return {"err": err, "ya1": ya1, "yah1": yah1}


def test_what_the_controllers_do_against_a_replay_attack(nominal):
    """Agent 1 sees its own nominal stream replayed 1.5 s late (looped) from t = 1 s on.

    What happens (asserted as comparisons between runs, never against timing):

    - y^c_1 = y_recorded carries no information on agent 1's true output (y^a = y_rec − y cancels
      it), so agent 1 runs in open loop on a plant with an unstable mode (eig(A_1) ∋ +1): with the
      standard controller its tracking error grows like e^t (1.2 → 18 at 3 s in this run);
    - the resilient controller does *worse*: its attack estimator integrates the mismatch between
      the replayed y and what its observer predicts and feeds ŷ^a back, which closes a positive
      loop (‖e_1‖ ≈ 5·10^4 at 3 s); ŷ^a_1 does not follow y^a_1. A replay attack is outside the
      paper's attack class (state-dependent, not generated by an exosystem);
    - the other five agents are unaffected to rounding: the leader-estimate consensus (ζ) that
      agent 1 shares does not use its sensor, so the damage stays local to the replayed agent.
    """
    d, path, _ = nominal
    sc = d.scenario
    T = DURATION
    dt = sc.timing.dt
    runs = {}
    for method in ("resilient", "standard"):
        book = AttackBook(sc, 2)
        r = book.command(
            wire.AdversaryCommand(
                op="start",
                attack=wire.AttackSpec(
                    agents=[1], signal={"kind": "replay", "file": str(path), "offset_s": 1.5}, start_s=1.0
                ),
            ),
            0.0,
        )
        assert r.ok, r.error
        runs[method] = (closed_loop(d, method, book, T), closed_loop(d, method, None, T))
    k1 = int(round(1.0 / dt))
    lines = []
    for method, (att, base) in runs.items():
        # before the attack starts, attacked and nominal runs coincide
        np.testing.assert_allclose(att["err"][:k1], base["err"][:k1], rtol=0, atol=1e-12)
        e1, e1_nom = att["err"][:, 0], base["err"][:, 0]
        assert e1[-1] > 10 * e1_nom[-1]  # agent 1 is lost
        # the other agents track exactly as without the attack
        np.testing.assert_allclose(att["err"][:, 1:], base["err"][:, 1:], rtol=1e-9, atol=1e-9)
        lines.append(
            f"{method}: ‖e_1‖(T) = {e1[-1]:.3g} (nominal {e1_nom[-1]:.3g}), "
            f"max ‖e_j‖(T) of the others = {att['err'][-1, 1:].max():.3g}"
        )
    res, std = runs["resilient"][0], runs["standard"][0]
    assert res["err"][-1, 0] > 10 * std["err"][-1, 0]  # the attack estimator makes it worse
    assert np.abs(res["yah1"][-1] - res["ya1"][-1]).max() > 0.5 * np.abs(res["ya1"][-1]).max()
    print("\nreplay attack on agent 1 (own stream, 1.5 s late, from t = 1 s): " + "; ".join(lines))


def _with_replay(sc, file: str, method: str = "standard"):
    from phalanx.core.scenario import Attack, ReplaySignal

    attack = Attack(agent=1, signal=ReplaySignal(kind="replay", file=file, offset_s=1.5), start_s=1.0)
    return sc.model_copy(
        update={"attacks": [attack], "controller": sc.controller.model_copy(update={"method": method})}
    )


def test_a_replay_attack_in_the_scenario_simulates_as_the_adversary_injects_it(nominal):
    """`simulate` models the replay attack (y^c = y_recorded) and matches the adversary's book
    driving the same step functions (closed_loop above), tick for tick."""
    d, path, _ = nominal
    sc = _with_replay(d.scenario, str(path))
    d2 = design(sc)
    for method in ("standard", "resilient"):
        res = simulate(
            d2, method, duration_s=DURATION, sample_s=sc.timing.dt, replay_loader=mcapio.recorded_sensor_series
        )
        book = AttackBook(sc, 2)  # loads the scenario's replay attack itself
        assert [a["signal"]["kind"] for a in book.listing(0.0)["attacks"]] == ["replay"]
        ref = closed_loop(d2, method, book, DURATION)
        got = np.linalg.norm(res.tracking_error, axis=2).T  # (samples, agents)
        np.testing.assert_allclose(got, ref["err"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.attack_true[0], ref["ya1"], rtol=1e-9, atol=1e-9)
    with pytest.raises(Exception, match=r"attacks\[0\]\.signal: a replay attack needs its recording read"):
        simulate(d2, "standard", duration_s=0.1)


def test_phalanx_simulate_reads_a_replay_scenario_relative_to_its_file(nominal, tmp_path):
    import json
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    d, path, _ = nominal
    shutil.copy(path, tmp_path / "nominal.mcap")
    spec = _with_replay(d.scenario, "nominal.mcap").model_dump(mode="json")
    (tmp_path / "replay.json").write_text(json.dumps(spec))
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = tmp_path / "r.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "simulate",
            str(tmp_path / "replay.json"),
            "--duration",
            "2",
            "--method",
            "standard",
            "--json",
            str(out),
            "--quiet",
        ],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    ref = simulate(
        design(_with_replay(d.scenario, str(path))),
        "standard",
        duration_s=2.0,
        sample_s=0.01,
        replay_loader=mcapio.recorded_sensor_series,
    )
    got = json.loads(out.read_text())
    np.testing.assert_allclose(np.array(got["E"], float), ref.E, rtol=1e-12, atol=1e-12)
    # a recording that is not there: one line naming the field and the file, exit 2
    spec["attacks"][0]["signal"]["file"] = "missing.mcap"
    (tmp_path / "bad.json").write_text(json.dumps(spec))
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "simulate", str(tmp_path / "bad.json"), "--duration", "1"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stderr
    assert "attacks[0].signal" in r.stderr and "missing.mcap" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_lockstep_swarm_under_a_scenario_replay_attack_equals_simulate(nominal, tmp_path):
    """The adversary process reads the scenario's recording and injects what `simulate` models:
    the lockstep run's --json equals the reference run's within 1e-9."""
    import json
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    d, path, _ = nominal
    shutil.copy(path, tmp_path / "nominal.mcap")
    sc = _with_replay(d.scenario, "nominal.mcap", method="resilient")
    sc = sc.model_copy(update={"attacks": [sc.attacks[0].model_copy(update={"start_s": 0.2})]})
    (tmp_path / "replay.json").write_text(json.dumps(sc.model_dump(mode="json")))
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}
    out = tmp_path / "up.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            str(tmp_path / "replay.json"),
            "--mode",
            "lockstep",
            "--duration",
            "0.5",
            "--json",
            str(out),
            "--no-dashboard",
            "--quiet",
            "--run",
            f"rpl{os.getpid()}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=500,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    live = json.loads(out.read_text())
    ref_sc = _with_replay(d.scenario, str(path), method="resilient")
    ref_sc = ref_sc.model_copy(update={"attacks": [ref_sc.attacks[0].model_copy(update={"start_s": 0.2})]})
    ref = simulate(
        design(ref_sc), "resilient", duration_s=0.5, sample_s=0.01, replay_loader=mcapio.recorded_sensor_series
    )
    E = np.array([np.nan if v is None else v for v in live["E"]], float)
    assert np.isfinite(E).all()
    np.testing.assert_allclose(E, ref.E, rtol=0, atol=1e-9)
    ya_live = np.array(live["attack"]["1"]["true"], float)
    np.testing.assert_allclose(ya_live, ref.attack_true[0], rtol=0, atol=1e-9)
    assert np.abs(ya_live[-1]).max() > 1e-3  # the replay was in force
