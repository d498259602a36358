"""A swarm under ``--secure``: mutual TLS and per-identity access control, for real.

- Lockstep: ``phalanx up --secure`` equals ``phalanx simulate`` (within 1e-9), and a healthy swarm
  logs no access-control denial (every key a process uses is in the key table of core/acl.py).
- Realtime (at the rate `--rate auto` picks; judged on convergence when the run is valid), with intruders
  joining the swarm's endpoint (the ``zenoh:`` line of ``phalanx up``):
  without a certificate, or with one of another CA, no session; holding agent-1's certificate,
  a ``ctl/adversary`` start gets no reply and starts nothing; garbage put on ``measured/2``,
  ``net/3``, ``estimate/2`` never reaches agents 2, 3 or netem (their ``dropped_bad`` counters stay,
  while the same garbage from the adversary's identity is counted at once), netem counts and
  logs the denied puts; a subscription to ``measured/2`` receives nothing while one to its own
  ``measured/1`` does; a forged liveliness token is not seen. The dashboard's REST call with the
  token still starts an attack; without it 401, with a wrong one 403.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from procs import PATIENCE_S, narrator

from phalanx.core import wire
from phalanx.shell import secure

pytestmark = [pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "paper-case1"
# the rate the machine sustains today (0.15 of a lockstep probe of this very swarm): a fixed 50 Hz
# overran on a slow day and E(t) diverged, which judged the machine, not the secure swarm
RATE = "auto"
DURATION = 45.0
TOKEN = "secure-test-token"
say, _skip = narrator("secure", "tests/test_secure.py")
ENV = {k: v for k, v in os.environ.items() if not k.startswith("PHALANX_")}
ENV.update(
    PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
)


def _phalanx(*args: str, timeout: float = 120, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env or ENV,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The swarm's certificates, and an intruder's set of the same names from another CA."""
    base = tmp_path_factory.mktemp("certs")
    good, evil = base / "good", base / "evil"
    for d in (good, evil):
        p = _phalanx("certs", str(d), "--scenario", SCENARIO, "--days", "1")
        assert p.returncode == 0, p.stderr
    return good, evil


def zenoh_cfg(
    directory: Path | None, identity: str | None, endpoint: str, *, mode: str = "peer", ca: Path | None = None
) -> object:
    """A session config as an outsider builds it: the swarm's endpoint, and this identity's TLS
    pieces and policy (``directory``), or only a CA to trust (``ca``: no certificate of its own)."""
    import zenoh

    cfg = zenoh.Config()

    def put(k: str, v: object) -> None:
        cfg.insert_json5(k, json.dumps(v))

    put("mode", mode)
    put("scouting/multicast/enabled", False)
    put("open/return_conditions/declares", False)
    put("connect/endpoints", [endpoint])
    if mode == "peer":  # (without a certificate of its own it cannot listen on TLS)
        put("listen/endpoints", ["tls/127.0.0.1:0" if directory is not None else "tcp/127.0.0.1:0"])
    if directory is not None and identity is not None:
        for k, v in secure.zenoh_pieces(secure.load_dir(directory), identity).items():
            put(k, v)
    if ca is not None:
        put("transport/link/tls/root_ca_certificate", str(ca))
        put("transport/link/tls/verify_name_on_connect", False)
    return cfg


def _close(*sessions: object) -> None:
    for s in sessions:
        try:
            s.close()  # type: ignore[attr-defined]
        except Exception:
            pass


# --------------------------------------------------------------------------------------------
# Lockstep


def test_lockstep_secure_equals_simulate(certs: tuple[Path, Path], tmp_path: Path) -> None:
    good, _ = certs
    got, want = tmp_path / "up.json", tmp_path / "sim.json"
    p = _phalanx(
        "up",
        SCENARIO,
        "--secure",
        str(good),
        "--mode",
        "lockstep",
        "--duration",
        "2",
        "--no-dashboard",
        "--quiet",
        "--run",
        f"seclock{os.getpid()}",
        "--json",
        str(got),
        timeout=400,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert re.search(r"^zenoh: tls/127\.0\.0\.1:\d+$", p.stdout, re.M), p.stdout
    # a healthy swarm: nothing any process sent was denied (the key table covers what the code uses)
    assert "access control: denied" not in p.stderr, p.stderr[-3000:]
    q = _phalanx("simulate", SCENARIO, "--duration", "2", "--quiet", "--json", str(want), timeout=300)
    assert q.returncode == 0, q.stderr
    a, b = json.loads(got.read_text()), json.loads(want.read_text())
    assert a["times"] == pytest.approx(b["times"], abs=1e-12)
    pairs = [(a[f], b[f]) for f in ("E", "estimator_error")]
    pairs += [(a["tracking_error"][agent], series) for agent, series in b["tracking_error"].items()]
    worst = max(float(np.max(np.abs(np.asarray(x, float) - np.asarray(y, float)))) for x, y in pairs)
    say(f"secure lockstep vs simulate: max difference {worst:.2e} over {len(a['times'])} samples")
    assert worst < 1e-9


# --------------------------------------------------------------------------------------------
# Realtime, with intruders


class Swarm:
    """``phalanx up --secure`` in realtime, its output, and a ``client`` observer of its statuses."""

    def __init__(self, good: Path, tmp: Path) -> None:
        import zenoh

        self.good, self.tmp = good, tmp
        self.run = f"secrt{os.getpid()}"
        self.json = tmp / "up.json"
        self.stderr_path = tmp / "up.err"
        self.lines: list[str] = []
        env = dict(ENV, PHALANX_TOKEN=TOKEN)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "phalanx",
                "up",
                SCENARIO,
                "--secure",
                str(good),
                "--run",
                self.run,
                "--mode",
                "realtime",
                "--rate",
                RATE,
                "--sample",
                "0.02",
                "--duration",
                repr(DURATION),
                "--port",
                "0",
                "--quiet",
                "--json",
                str(self.json),
            ],
            stdout=subprocess.PIPE,
            stderr=open(self.stderr_path, "w"),
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            cwd=ROOT,
        )
        threading.Thread(target=self._read, daemon=True).start()
        self.endpoint = self._line("zenoh: ", 120)
        self.url = self._line("dashboard: ", 240).split()[0].rstrip("/")
        zenoh.init_log_from_env_or("error")
        self.status: dict[str, wire.StatusMsg] = {}
        self.observer = zenoh.open(zenoh_cfg(good, "client", self.endpoint))
        self._sub = self.observer.declare_subscriber(wire.key(self.run, "status", "**"), self._on_status)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def _line(self, prefix: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in self.lines:
                if line.startswith(prefix):
                    return line[len(prefix) :].strip()
            if self.proc.poll() is not None:
                raise AssertionError(f"phalanx up exited ({self.proc.returncode}):\n{self.stderr()[-3000:]}")
            time.sleep(0.1)
        raise AssertionError(f"no '{prefix}' line from phalanx up in {timeout} s:\n{self.stderr()[-3000:]}")

    def _on_status(self, sample: object) -> None:
        try:
            m = wire.decode(sample.payload.to_bytes(), wire.StatusMsg)  # type: ignore[attr-defined]
        except wire.BadMessage:
            return
        self.status[f"{m.role}/{m.ident}"] = m

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def counter(self, who: str, name: str) -> int:
        m = self.status.get(who)
        return int(m.counters.get(name, 0)) if m is not None else -1

    def wait(self, cond, timeout: float, what: str) -> None:  # noqa: ANN001
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            time.sleep(0.1)
        raise AssertionError(f"timed out ({timeout:g} s) waiting for {what}")

    def attack_ids(self) -> list[str]:
        cmd = wire.encode(wire.AdversaryCommand(op="list"))
        for r in self.observer.get(wire.control_key(self.run, "adversary"), payload=cmd, timeout=5):
            if r.ok is not None:
                reply = wire.decode(r.ok.payload.to_bytes(), wire.CommandReply)
                return sorted(str(a["id"]) for a in reply.data["attacks"])
        raise AssertionError("the adversary did not answer the client's list")

    def close(self) -> None:
        _close(self.observer)
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="module")
def swarm(certs: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory):
    s = Swarm(certs[0], tmp_path_factory.mktemp("secure-rt"))
    try:
        s.wait(lambda: s.status.get("agent/6") is not None and s.status["agent/6"].tick > 50, 240, "the swarm ticking")
        say(f"secure swarm ticking on {s.endpoint}; dashboard {s.url}")
        s.healthy_log = s.stderr()
        yield s
    finally:
        s.close()


def test_healthy_secure_swarm_denies_nothing(swarm: Swarm) -> None:
    assert "access control: denied" not in swarm.healthy_log, swarm.healthy_log[-3000:]
    for who in ("agent/1", "agent/6", "leader/0", "netem/0", "adversary/0"):
        swarm.wait(lambda w=who: w in swarm.status, PATIENCE_S, f"a status of {who}")
        assert swarm.counter(who, "acl_denied") == 0, (who, swarm.status[who].counters)


def test_no_certificate_or_wrong_ca_opens_no_session(swarm: Swarm, certs: tuple[Path, Path]) -> None:
    import zenoh

    good, evil = certs
    cases = {
        "no certificate": dict(directory=None, identity=None, ca=good / "ca.pem"),
        "another CA's agent-1": dict(directory=evil, identity="agent-1"),
    }
    for name, kw in cases.items():
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(zenoh_cfg(endpoint=swarm.endpoint, mode="client", **kw))  # type: ignore[arg-type]
        # a peer opens a session of its own but reaches nobody and hears nothing
        s = zenoh.open(zenoh_cfg(endpoint=swarm.endpoint, mode="peer", **kw))  # type: ignore[arg-type]
        heard: list[str] = []
        sub = s.declare_subscriber(wire.key(swarm.run, "**"), lambda smp, h=heard: h.append(str(smp.key_expr)))
        try:
            time.sleep(2.0)
            assert list(s.info.peers_zid()) == [] and heard == [], (name, heard[:3])
        finally:
            sub.undeclare()
            _close(s)
        say(f"{name}: no session (client open refused; a peer reaches no one)")
    # trusting the swarm's CA (public) but presenting a certificate of another CA
    cfg = zenoh_cfg(evil, "agent-1", swarm.endpoint, mode="client", ca=good / "ca.pem")
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(cfg)
    swarm.wait(
        lambda: "[up] TLS: refused a connection" in swarm.stderr(), PATIENCE_S, "up's log of the refused handshakes"
    )


def test_intruder_with_agent1_certificate_cannot_start_an_attack(swarm: Swarm) -> None:
    import zenoh

    before = swarm.attack_ids()
    intruder = zenoh.open(zenoh_cfg(swarm.good, "agent-1", swarm.endpoint))
    try:
        swarm.wait(lambda: len(list(intruder.info.peers_zid())) >= 9, 20, "the intruder meshing with the swarm")
        spec = wire.AttackSpec(agents=[2], signal={"kind": "bias", "value": [5, 5]})
        cmd = wire.AdversaryCommand(op="start", attack=spec)
        replies = list(intruder.get(wire.control_key(swarm.run, "adversary"), payload=wire.encode(cmd), timeout=3))
        assert replies == []
        time.sleep(0.5)
        assert swarm.attack_ids() == before
        say(f"agent-1's certificate: ctl/adversary start got {len(replies)} replies; attacks still {before}")
    finally:
        _close(intruder)


def test_intruder_puts_never_reach_agents_or_netem(swarm: Swarm) -> None:
    import zenoh

    n = 40
    watched = {("agent/2", "dropped_bad"), ("agent/3", "dropped_bad"), ("netem/0", "dropped_bad")}
    before = {w: swarm.counter(*w) for w in watched}
    denied0 = swarm.counter("netem/0", "acl_denied")
    intruder = zenoh.open(zenoh_cfg(swarm.good, "agent-1", swarm.endpoint))
    try:
        swarm.wait(lambda: len(list(intruder.info.peers_zid())) >= 9, 20, "the intruder meshing with the swarm")
        keys = (wire.measured_key(swarm.run, 2), wire.delivery_key(swarm.run, 3), wire.estimate_key(swarm.run, 2))
        for _ in range(n):
            for key in keys:
                intruder.put(key, b"intruder garbage")
            time.sleep(0.05)
        # netem subscribes estimate/*: the intruder's puts reach it and its access control denies each
        swarm.wait(
            lambda: swarm.counter("netem/0", "acl_denied") - denied0 == n, PATIENCE_S, f"netem counting {n} denied puts"
        )
        # one more status of every watched process (each sends one a second, stamped with its tick)
        ticks = {w: swarm.status[w[0]].tick for w in watched}
        swarm.wait(
            lambda: all(swarm.status[w[0]].tick > ticks[w] for w in watched), PATIENCE_S, "a newer status of each"
        )
        after = {w: swarm.counter(*w) for w in watched}
        assert after == before, (before, after)
    finally:
        _close(intruder)
    say(f"intruder's {n} x 3 garbage puts: counters {after} unchanged; netem denied {n}")
    log = swarm.stderr()
    lines = [
        ln
        for ln in log.splitlines()
        if ln.startswith(f"[netem] access control: denied Put on {wire.estimate_key(swarm.run, 2)} from agent-1")
    ]
    assert 1 <= len(lines) <= 5, lines  # ~2 s of puts: at most once per second (plus the first)
    # the same garbage from the adversary's identity (which owns measured/*) is delivered and counted
    # (not every one: a realtime agent reads the newest message per key of a backlog, so garbage
    # followed at once by the real y^c of the tick is superseded unread)
    adv = zenoh.open(zenoh_cfg(swarm.good, "adversary", swarm.endpoint))
    try:
        swarm.wait(lambda: len(list(adv.info.peers_zid())) >= 9, 20, "the second adversary meshing")
        for _ in range(n // 2):
            adv.put(wire.measured_key(swarm.run, 2), b"adversary garbage")
            time.sleep(0.05)
        swarm.wait(
            lambda: swarm.counter("agent/2", "dropped_bad") > before[("agent/2", "dropped_bad")],
            PATIENCE_S,
            "agent 2 counting the adversary identity's garbage",
        )
        say(
            f"the adversary identity's {n // 2} garbage puts: agent 2 counted "
            f"{swarm.counter('agent/2', 'dropped_bad') - before[('agent/2', 'dropped_bad')]} as dropped_bad"
        )
    finally:
        _close(adv)


def test_intruder_subscription_receives_nothing(swarm: Swarm) -> None:
    import zenoh

    intruder = zenoh.open(zenoh_cfg(swarm.good, "agent-1", swarm.endpoint))
    got = {"measured/2": 0, "measured/1": 0, "client measured/2": 0}

    def count(name: str):  # noqa: ANN202
        def cb(_sample: object) -> None:
            got[name] += 1

        return cb

    subs = [
        intruder.declare_subscriber(wire.measured_key(swarm.run, 2), count("measured/2")),
        intruder.declare_subscriber(wire.measured_key(swarm.run, 1), count("measured/1")),
        swarm.observer.declare_subscriber(wire.measured_key(swarm.run, 2), count("client measured/2")),
    ]
    token = intruder.liveliness().declare_token(wire.alive_key(swarm.run, "agent", 9))
    try:
        # traffic flows and the intruder is connected: its own measured/1 and the client's measured/2
        # arrive (counted, not timed: a slow machine takes longer to deliver as many)
        swarm.wait(
            lambda: got["client measured/2"] > 20 and got["measured/1"] > 20, PATIENCE_S, "measured/1 and /2 flowing"
        )
        health = httpx.get(swarm.url + "/api/health", timeout=5).json()
    finally:
        for s in subs:
            s.undeclare()
        token.undeclare()
        _close(intruder)
    say(f"subscriptions: {got}")
    assert got["measured/2"] == 0
    assert "agent/9" not in health["connected"]  # a token agent-1 may not declare
    assert health["secure"] is True
    assert {"agent/1", "agent/6", "leader/0", "netem/0", "adversary/0", "up/0"} <= set(health["connected"])
    assert health["denials"]["netem/0"]["acl_denied"] >= 40


def test_rest_token_is_still_the_way_in(swarm: Swarm) -> None:
    body = {"agents": [2], "signal": {"kind": "bias", "value": [0.5, -0.5]}, "duration_s": 2}
    before = swarm.attack_ids()
    r = httpx.post(swarm.url + "/api/attacks", json=body, timeout=10)
    assert r.status_code == 401
    r = httpx.post(swarm.url + "/api/attacks", json=body, headers={"Authorization": "Bearer wrong"}, timeout=10)
    assert r.status_code == 403
    assert swarm.attack_ids() == before
    r = httpx.post(swarm.url + "/api/attacks", json=body, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
    assert r.status_code == 201, r.text
    ids = r.json()["ids"]
    assert set(ids) <= set(swarm.attack_ids()) and set(ids) - set(before)
    say(f"REST with the token started {ids}; without it 401, with a wrong one 403")


def test_secure_realtime_swarm_converges(swarm: Swarm) -> None:
    rc = swarm.proc.wait(DURATION + 240)
    err = swarm.stderr()
    # 3 = the machine could not keep the rate even at --rate auto (a realtime overrun): then the run
    # must say it is invalid, and its E(t) is not a result to judge
    assert rc in (0, 3), err[-3000:]
    res = json.loads(swarm.json.read_text())
    rt = res["realtime"]
    assert rt["invalid"] == (rc == 3), (rc, rt["invalid"])
    pairs = [(t, e) for t, e in zip(res["times"], res["E"], strict=True) if e is not None]
    e5 = min(pairs, key=lambda p: abs(p[0] - 5.0))[1]
    t_end, e_end = pairs[-1]
    misses = {n: p.get("miss_ratio", p.get("misses")) for n, p in res.get("realtime", {}).get("processes", {}).items()}
    say(
        f"secure realtime at {rt['rate_hz']:g} Hz: E(5) = {e5:.3g}, E({t_end:.1f}) = {e_end:.3g}; exit {rc}; "
        f"misses {misses}"
    )
    assert t_end > 0.8 * DURATION
    if rc == 3:
        return  # flagged invalid, said so (above): nothing more is promised of an overrun
    assert all(math.isfinite(e) for _, e in pairs)
    assert e_end < 0.3 * e5
