"""Many hosts: the same processes in two network namespaces, joined only by Zenoh endpoints.

The test makes its own two "hosts" (network namespaces ``phx<pid>c`` and ``phx<pid>s``) joined by
one veth pair with addresses of its own (10.200.<n>.1 and .2/24, which exist only inside those
namespaces, so no traffic leaves them), then runs the Case 1 swarm across them:

- control host 10.200.<n>.1: leader (the seed peer: ``--listen tcp/10.200.<n>.1:7447``), netem,
  adversary, dashboard and recorder (``--connect tcp/10.200.<n>.1:7447 --listen tcp/10.200.<n>.1:0``);
- swarm host 10.200.<n>.2: the six agents (``--connect tcp/10.200.<n>.1:7447 --listen tcp/10.200.<n>.2:0``).

Multicast scouting is off (runtime.zenoh_config); the peers find each other by gossip through the seed.
In lockstep the recorded E(t) must equal the reference simulator's (the run converges exactly as
`phalanx simulate` says). Namespaces are deleted (with the veth) and processes ended in ``finally``.

Needs root and iproute2's ``ip``; skipped with the reason printed otherwise.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from procs import narrator

pytestmark = [pytest.mark.netns, pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "paper-case1"
DURATION = 4.0  # s of run time (4000 lockstep ticks)
AGENTS = [1, 2, 3, 4, 5, 6]
say, _skip = narrator("netns", "tests/test_netns.py")


if not sys.platform.startswith("linux"):
    _skip("network namespaces need Linux")
if os.geteuid() != 0:
    _skip("needs root to create network namespaces (ip netns add)")
if shutil.which("ip") is None:
    _skip("needs iproute2's `ip` (apt-get install iproute2)")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and p.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {p.stderr.strip()}")
    return p


class Hosts:
    """Two namespaces and one veth pair between them; nothing else is touched."""

    def __init__(self) -> None:
        tag = f"phx{os.getpid() % 10_000_000}"
        self.ctl, self.swarm = f"{tag}c", f"{tag}s"
        self.veth_c, self.veth_s = f"{tag}c0", f"{tag}s0"
        n = os.getpid() % 250 + 1
        self.ctl_ip, self.swarm_ip = f"10.200.{n}.1", f"10.200.{n}.2"

    def create(self) -> None:
        ip("netns", "add", self.ctl)
        ip("netns", "add", self.swarm)
        # created inside ctl and moved into swarm: the pair never exists in the host's namespace
        ip("-n", self.ctl, "link", "add", self.veth_c, "type", "veth", "peer", "name", self.veth_s)
        ip("-n", self.ctl, "link", "set", self.veth_s, "netns", self.swarm)
        ip("-n", self.ctl, "addr", "add", f"{self.ctl_ip}/24", "dev", self.veth_c)
        ip("-n", self.swarm, "addr", "add", f"{self.swarm_ip}/24", "dev", self.veth_s)
        for ns, dev in ((self.ctl, self.veth_c), (self.swarm, self.veth_s)):
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "set", dev, "up")

    def destroy(self) -> None:
        for ns in (self.ctl, self.swarm):
            ip("netns", "del", ns, check=False)  # takes its end of the veth with it


@pytest.fixture()
def hosts():
    h = Hosts()
    try:
        h.create()
    except RuntimeError as err:
        h.destroy()
        _skip(f"cannot create network namespaces here: {err}")
    try:
        yield h
    finally:
        h.destroy()
        left = ip("netns", "list").stdout
        assert h.ctl not in left and h.swarm not in left, left


class Procs:
    def __init__(self, logdir: Path, secure: Path | None = None) -> None:
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(
            os.environ,
            PYTHONUNBUFFERED="1",
            PHALANX_TOKEN="netns-test",
            PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        )
        for k in (
            "PHALANX_ZENOH_CONNECT",
            "PHALANX_ZENOH_LISTEN",
            "PHALANX_ZENOH_MODE",
            "PHALANX_EPOCH",
            "PHALANX_RATE",
            "PHALANX_SECURE",
        ):
            self.env.pop(k, None)
        if secure is not None:  # every process by its environment, as on real hosts
            self.env["PHALANX_SECURE"] = str(secure)

    def start(self, name: str, ns: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.logdir / f"{name}.log", "w")
        p = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", *argv],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=self.env,
            cwd=ROOT,
            start_new_session=True,
        )
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        try:
            return (self.logdir / f"{name}.log").read_text()[-3000:]
        except OSError:
            return ""

    def logs(self) -> str:
        return "\n".join(f"--- {n} (rc {p.poll()})\n{self.log(n)}" for n, p in self.procs.items())

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        return p.returncode

    def stop_all(self) -> None:
        for name in list(self.procs):
            self.stop(name, timeout=10.0)


def _wait_file(path: Path, procs: Procs, name: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            return
        if procs.procs[name].poll() is not None:
            raise AssertionError(f"{name} exited with {procs.procs[name].returncode}\n{procs.log(name)}")
        time.sleep(0.2)
    raise AssertionError(f"{name}: no heartbeat after {timeout:g} s\n{procs.log(name)}")


def _in_ns(ns: str, code: str, timeout: float = 20) -> str:
    p = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    if p.returncode != 0:
        raise AssertionError(p.stderr[-2000:])
    return p.stdout


def test_namespaces_are_isolated_hosts(hosts: Hosts) -> None:
    """The two hosts see each other only over the veth, and have no route anywhere else."""
    for ns in (hosts.ctl, hosts.swarm):
        routes = ip("-n", ns, "route", "show").stdout
        assert "default" not in routes, routes
        links = ip("-n", ns, "-o", "link", "show").stdout
        assert len(links.strip().splitlines()) == 2, links  # lo + its veth end
    code = (
        "import socket,sys; s=socket.socket(); s.settimeout(3); "
        f"s.bind(('{hosts.ctl_ip}', 0)); s.listen(1); print(s.getsockname()[1], flush=True); c,_=s.accept(); c.sendall(b'ok')"
    )
    srv = subprocess.Popen(
        ["ip", "netns", "exec", hosts.ctl, sys.executable, "-c", code], stdout=subprocess.PIPE, text=True
    )
    try:
        port = int(srv.stdout.readline())
        got = _in_ns(
            hosts.swarm,
            f"import socket; c=socket.create_connection(('{hosts.ctl_ip}', {port}), 3); print(c.recv(2).decode())",
        )
        assert got.strip() == "ok"
    finally:
        srv.kill()
        srv.wait()


def test_swarm_across_two_hosts_converges(hosts: Hosts) -> None:
    _swarm_across_two_hosts(hosts, secure=None)


def test_secure_swarm_across_two_hosts_converges(hosts: Hosts) -> None:
    """The same run under ``--secure`` (PHALANX_SECURE on every process): tls/ endpoints only, mutual
    TLS, per-identity access control, the dashboard on HTTPS with the swarm CA's certificate for the
    control host's address; nothing any process sent is denied."""
    certs = Path(tempfile.mkdtemp(prefix="phalanx-netns-certs-")) / "certs"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "certs",
            str(certs),
            "--scenario",
            SCENARIO,
            "--days",
            "1",
            "--host",
            hosts.ctl_ip,
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr
    try:
        logs = _swarm_across_two_hosts(hosts, secure=certs)
        assert "access control: denied" not in logs, logs[-3000:]
    finally:
        shutil.rmtree(certs.parent, ignore_errors=True)


def _swarm_across_two_hosts(hosts: Hosts, secure: Path | None) -> str:
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-netns-"))
    procs = Procs(tmp, secure)
    proto = "tls" if secure is not None else "tcp"
    seed = f"{proto}/{hosts.ctl_ip}:7447"
    run = f"netns{os.getpid()}"
    common = [
        "--run",
        run,
        "--mode",
        "lockstep",
        "--duration",
        repr(DURATION),
        "--zenoh-mode",
        "peer",
        "--connect",
        seed,
    ]
    ctl_listen = ["--listen", f"{proto}/{hosts.ctl_ip}:0"]
    swarm_listen = ["--listen", f"{proto}/{hosts.swarm_ip}:0"]
    https = ["--https"] if secure is not None else []  # under --secure a non-loopback dashboard needs HTTPS
    rec = tmp / "run.mcap"
    try:
        # control host: the leader is the seed peer, everything else connects to it
        hb = {n: tmp / f"{n}.hb" for n in ["leader", "recorder", "netem", "adversary", "dashboard", *map(str, AGENTS)]}
        procs.start(
            "leader",
            hosts.ctl,
            [
                "leader",
                SCENARIO,
                "--id",
                "0",
                "--run",
                run,
                "--mode",
                "lockstep",
                "--duration",
                repr(DURATION),
                "--zenoh-mode",
                "peer",
                "--listen",
                seed,
                "--heartbeat",
                str(hb["leader"]),
            ],
        )
        _wait_file(hb["leader"], procs, "leader", 60)
        procs.start(
            "recorder",
            hosts.ctl,
            [
                "recorder",
                str(rec),
                "--scenario",
                SCENARIO,
                "--run",
                run,
                "--duration",
                repr(DURATION),
                "--zenoh-mode",
                "peer",
                "--connect",
                seed,
                *ctl_listen,
                "--heartbeat",
                str(hb["recorder"]),
            ],
        )
        procs.start(
            "netem",
            hosts.ctl,
            ["netem", SCENARIO, *common, *ctl_listen, "--await", "recorder/0", "--heartbeat", str(hb["netem"])],
        )
        procs.start(
            "adversary", hosts.ctl, ["adversary", SCENARIO, *common, *ctl_listen, "--heartbeat", str(hb["adversary"])]
        )
        procs.start(
            "dashboard",
            hosts.ctl,
            [
                "dashboard",
                SCENARIO,
                "--run",
                run,
                "--host",
                hosts.ctl_ip,
                "--port",
                "8000",
                "--mode",
                "lockstep",
                "--connect",
                seed,
                *ctl_listen,
                *https,
                "--heartbeat",
                str(hb["dashboard"]),
            ],
        )
        for n in ("recorder", "netem", "adversary", "dashboard"):
            _wait_file(hb[n], procs, n, 90)
        say("control host up: leader (seed), recorder, netem, adversary, dashboard")
        # swarm host: the six agents
        for i in AGENTS:
            procs.start(
                f"agent-{i}",
                hosts.swarm,
                ["agents", SCENARIO, "--id", str(i), *common, *swarm_listen, "--heartbeat", str(hb[str(i)])],
            )
        # the dashboard on the control host sees the agents of the other host (liveliness over the veth)
        verify = f"ssl.create_default_context(cafile={str(secure / 'ca.pem')!r})" if secure is not None else "True"
        health_code = (
            "import httpx,json,ssl,time\n"
            f"u='{'https' if secure is not None else 'http'}://{hosts.ctl_ip}:8000/api/health'\n"
            f"v={verify}\n"
            "end=time.time()+90\n"
            "while time.time()<end:\n"
            "    try:\n"
            "        p=httpx.get(u,timeout=2,verify=v).json()['processes']\n"
            f"        if all(p.get(f'agent/{{i}}') for i in {AGENTS}): print(json.dumps(p)); break\n"
            "    except Exception: pass\n"
            "    time.sleep(0.2)\n"
        )
        seen = _in_ns(hosts.ctl, health_code, timeout=120).strip()
        assert seen, f"the dashboard never saw all six agents alive\n{procs.logs()}"
        say(f"dashboard on {hosts.ctl_ip} sees {seen}")

        swarm = ["leader", "netem", "adversary", *(f"agent-{i}" for i in AGENTS)]
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and any(procs.procs[n].poll() is None for n in swarm):
            time.sleep(0.5)
        rcs = {n: procs.procs[n].poll() for n in swarm}
        say(f"swarm processes finished: {rcs}")
        assert all(rc == 0 for rc in rcs.values()), f"{rcs}\n{procs.logs()}"
        assert procs.stop("recorder", 60) == 0, procs.log("recorder")
        procs.stop("dashboard")
    finally:
        procs.stop_all()

    # what was recorded on the control host equals the reference simulation: the run converges
    rep, ref = tmp / "report.json", tmp / "sim.json"
    for cmd in (
        ["report", str(rec), "--json", str(rep)],
        ["simulate", SCENARIO, "--duration", repr(DURATION), "--quiet", "--json", str(ref)],
    ):
        p = subprocess.run(
            [sys.executable, "-m", "phalanx", *cmd], capture_output=True, text=True, timeout=300, cwd=ROOT
        )
        assert p.returncode == 0, p.stderr[-3000:]
    got, want = json.loads(rep.read_text()), json.loads(ref.read_text())
    sim = {round(t, 6): e for t, e in zip(want["times"], want["E"], strict=True)}
    pairs = [
        (t, e, sim[round(t, 6)])
        for t, e in zip(got["times"], got["E"], strict=True)
        if round(t, 6) in sim and e is not None
    ]
    assert len(pairs) >= 0.9 * len(want["times"]), (len(pairs), len(want["times"]))
    worst = max(abs(e - r) for _, e, r in pairs)
    e0, e_end = pairs[0][1], pairs[-1][1]
    say(
        f"recorded E(0) = {e0:.4g}, E({pairs[-1][0]:g}) = {e_end:.4g}; max |E - E_simulate| = {worst:.2e} over {len(pairs)} samples"
    )
    assert all(math.isfinite(e) for _, e, _ in pairs)
    assert worst < 1e-6, worst
    assert e_end < 0.5 * e0, (e0, e_end)
    logs = "\n".join(f.read_text(errors="replace") for f in sorted(tmp.glob("*.log")))
    shutil.rmtree(tmp, ignore_errors=True)
    return logs
