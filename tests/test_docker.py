"""The Case 1 swarm under docker compose, on this machine's Docker Engine.

Builds the image once (tests/docker/build_image.sh: a debootstrapped bookworm base, since there is
no registry here, then the Dockerfile on it, tagged phalanx:test), then with its own compose project:
``up -d``, waits for every container to be healthy, checks the dashboard's REST API, starts an attack
through POST /api/attacks, watches E(t) converge and stay bounded as in the realtime run, ``docker
kill``s one agent and sees the others go on, ``down`` (SIGTERM: the recorder finishes the MCAP file
in its volume) and reads the recording. Always ``down -v`` at the end.

Skipped, with the reason printed, when there is no Docker Engine or no compose tool.
Environment: PHALANX_TEST_BASE_IMAGE (a base image to use instead of debootstrapping one, e.g.
python:3.11-slim where a registry is reachable), PHALANX_TEST_IMAGE (default phalanx:test),
PHALANX_TEST_SKIP_BUILD=1 (reuse the image as it is).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from procs import narrator

from phalanx.shell.ports import free_port as _free_port

pytestmark = [pytest.mark.docker, pytest.mark.slow, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[1]
IMAGE = os.environ.get("PHALANX_TEST_IMAGE", "phalanx:test")
RUN = "dockertest"
AGENTS = [1, 2, 3, 4, 5, 6]
T_ATTACK = 20.5  # run time of the REST attack, s: after E(18..20) is compared with the reference
# the compose default PHALANX_RATE is auto: the router picks the rate; the test reads it off the run
SERVICES = ["zenoh", "recorder", "leader", "netem", "adversary", "dashboard"] + [f"agent-{i}" for i in AGENTS]
say, _skip = narrator("docker", "tests/test_docker.py")


def _compose_cmd() -> list[str] | None:
    for cmd in (["docker", "compose"], ["docker-compose"]):
        if shutil.which(cmd[0]) is None:
            continue
        try:
            if subprocess.run(cmd + ["version"], capture_output=True, timeout=30).returncode == 0:
                return cmd
        except (OSError, subprocess.TimeoutExpired):
            pass
    return None


if shutil.which("docker") is None:
    _skip("no docker client on PATH (no Docker Engine on this machine)")
try:
    _info = subprocess.run(
        ["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True, timeout=30
    )
except subprocess.TimeoutExpired:
    _skip("`docker info` timed out: the Docker Engine does not answer")
if _info.returncode != 0 or not _info.stdout.strip():
    _why = ((_info.stderr or "").strip().splitlines() or ["no answer"])[-1]
    _skip(f"no Docker Engine answers `docker info`: {_why}")
COMPOSE = _compose_cmd()
if COMPOSE is None:
    _skip("no compose tool (neither `docker compose` nor `docker-compose` works)")


def sh(
    cmd: list[str], *, timeout: float = 120, check: bool = True, env: dict | None = None
) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


class Project:
    """One compose project of our own (name, ports and token), torn down with -v."""

    def __init__(self) -> None:
        self.name = f"phalanxtest{os.getpid()}"
        self.port = _free_port()
        self.token = secrets.token_hex(12)
        self.env = dict(os.environ)
        self.env.update(
            PHALANX_IMAGE=IMAGE,
            PHALANX_RUN=RUN,
            PHALANX_TOKEN=self.token,
            PHALANX_DASHBOARD_PORT=str(self.port),
            COMPOSE_PROJECT_NAME=self.name,
        )
        self.env.pop("PHALANX_EPOCH", None)
        self.base = f"http://127.0.0.1:{self.port}"

    def compose(self, *args: str, timeout: float = 180, check: bool = True) -> subprocess.CompletedProcess:
        return sh(
            [*COMPOSE, "-p", self.name, "-f", str(ROOT / "docker-compose.yml"), *args],
            timeout=timeout,
            check=check,
            env=self.env,
        )

    def _containers(self) -> dict[str, str]:
        """service -> container id, from the compose labels (one docker call, not one compose call each)."""
        p = sh(
            [
                "docker",
                "ps",
                "-a",
                "--filter",
                f"label=com.docker.compose.project={self.name}",
                "--format",
                '{{.ID}} {{.Label "com.docker.compose.service"}}',
            ],
            check=False,
        )
        return {svc: cid for cid, svc in (line.split() for line in p.stdout.splitlines() if line.strip())}

    def container(self, service: str) -> str:
        cid = self._containers().get(service)
        assert cid, f"no container for {service}"
        return cid

    def health(self) -> dict[str, str]:
        ids = self._containers()
        out = {svc: "absent" for svc in SERVICES}
        if ids:
            p = sh(
                [
                    "docker",
                    "inspect",
                    "-f",
                    '{{index .Config.Labels "com.docker.compose.service"}} {{.State.Status}}/{{if .State.Health}}{{.State.Health.Status}}{{end}}',
                    *ids.values(),
                ],
                check=False,
            )
            for line in p.stdout.splitlines():
                svc, _, st = line.partition(" ")
                out[svc] = st
        return out

    def logs(self) -> str:
        return self.compose("logs", "--no-color", "--tail", "40", check=False, timeout=60).stdout[-12000:]

    def volume(self) -> str:
        return f"{self.name}_recordings"


@pytest.fixture(scope="module")
def image() -> str:
    if os.environ.get("PHALANX_TEST_SKIP_BUILD") == "1":
        sh(["docker", "image", "inspect", IMAGE])
        return IMAGE
    env = dict(os.environ, PHALANX_IMAGE=IMAGE)
    if os.environ.get("PHALANX_TEST_BASE_IMAGE"):
        env["PHALANX_BASE_IMAGE"] = os.environ["PHALANX_TEST_BASE_IMAGE"]
    t = time.monotonic()
    sh(["bash", str(ROOT / "tests/docker/build_image.sh")], timeout=900, env=env)
    say(f"image {IMAGE} built in {time.monotonic() - t:.0f} s")
    return IMAGE


def _get(client, path: str):
    r = client.get(path)
    r.raise_for_status()
    return r.json()


def _wait(what: str, fn, timeout: float, every: float = 1.0):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            last = fn()
            if last:
                return last
        except Exception as err:  # noqa: BLE001 - polled until the deadline
            last = err
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (last: {last!r})")


def test_compose_case1_realtime(image: str) -> None:
    import httpx

    proj = Project()
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-docker-"))
    try:
        t = time.monotonic()
        proj.compose("up", "-d", "--no-build", timeout=300)
        say(f"compose up -d returned in {time.monotonic() - t:.0f} s (project {proj.name}, dashboard port {proj.port})")

        last_say = [0.0]

        def all_healthy():
            h = proj.health()
            if time.monotonic() - last_say[0] > 20:
                last_say[0] = time.monotonic()
                say(f"health: {h}")
            bad = {k: v for k, v in h.items() if v != "running/healthy"}
            if any(v.startswith(("exited", "dead")) for v in bad.values()):
                raise AssertionError(f"a container stopped: {bad}\n{proj.logs()}")
            return h if not bad else None

        try:
            _wait("every container healthy", all_healthy, 240, 2.0)
        except AssertionError as err:
            raise AssertionError(f"{err}\n{proj.health()}\n{proj.logs()}") from None
        say("all 12 containers healthy")

        auth = {"Authorization": f"Bearer {proj.token}"}
        with httpx.Client(base_url=proj.base, timeout=10.0) as client:
            health = _get(client, "/api/health")
            assert health["run"] == RUN and health["zenoh"], health
            expected = {f"agent/{i}" for i in AGENTS} | {"leader/0", "netem/0", "adversary/0"}

            def procs_alive():
                p = _get(client, "/api/health")["processes"]
                return p if all(p.get(k) for k in expected) else None

            _wait("every process alive in /api/health", procs_alive, 60)

            # the run starts at the router's epoch; then E(t) must fall as in the realtime run
            def state_at(t_min: float):
                s = _get(client, "/api/state")
                return s if s.get("t") is not None and s["t"] >= t_min and s.get("E") is not None else None

            s = _wait("the run to start (t >= 1 s in /api/state)", lambda: state_at(1.0), 300)
            rate = s["tick"] / s["t"]  # t = tick·dt: the rate the router picked (--rate auto)
            say(f"run started: t = {s['t']:.2f} s at {rate:.0f} Hz, dashboard E = {s['E']:.3g}, mode {s['mode']}")
            assert s["mode"] == "realtime", s["mode"]
            dash: list[tuple[float, float]] = []

            def sample_until(t_end: float) -> dict:
                while True:
                    st = _get(client, "/api/state")
                    if st.get("t") is not None and st.get("E") is not None:
                        dash.append((st["t"], st["E"]))
                        if st["t"] >= t_end:
                            return st
                    time.sleep(0.5)

            sample_until(T_ATTACK)
            assert all(math.isfinite(e) for _, e in dash), dash
            say(f"dashboard E(t): {_fmt(dash)}")

            # an attack through the REST API: mutating calls need the token
            body = {
                "agents": [2, 5],
                "signal": {"kind": "ramp", "slope": [0.2, -0.1]},
                "start_s": None,
                "duration_s": None,
            }
            assert client.post("/api/attacks", json=body).status_code == 401
            r = client.post("/api/attacks", json=body, headers=auth)
            assert r.status_code == 201, r.text
            attack = r.json()
            t_attack = _get(client, "/api/state")["t"]
            say(f"attack started at t = {t_attack:.2f} s: {attack}")

            def attack_listed():
                ids = {a.get("id") for a in _get(client, "/api/attacks")["attacks"]}
                return ids if set(attack["ids"]) <= ids else None

            _wait("the attack in GET /api/attacks", attack_listed, 60, 0.5)
            sample_until(t_attack + 6.0)

            # one agent container dies: the others go on
            victim = proj.container("agent-6")
            killed_at = _get(client, "/api/state")
            sh(["docker", "kill", victim])
            say(f"killed agent-6 at t = {killed_at['t']:.2f} s")
            ticks0 = {a["id"]: a["tick"] for a in killed_at["agents"]}

            def gone():
                p = _get(client, "/api/health")["processes"]
                return p if p.get("agent/6") is False else None

            _wait("agent/6 reported dead in /api/health", gone, 60, 0.5)

            # the others go on: each advances 5 s of its own ticks (waited for, not timed)
            def others_moved():
                st_ = _get(client, "/api/state")
                ticks1 = {a["id"]: a["tick"] for a in st_["agents"]}
                moved_ = {i: ticks1[i] - ticks0[i] for i in AGENTS}
                return (st_, moved_) if all(moved_[i] >= 5.0 * rate for i in AGENTS[:-1]) else None

            try:
                st, moved = _wait("the other agents to tick 5 s more after the kill", others_moved, 120, 0.5)
            except AssertionError as err:
                raise AssertionError(f"{err}: an agent stopped after agent 6 was killed") from None
            say(f"after the kill: ticks advanced {moved}")
            h = proj.health()
            alive = [f"agent-{i}" for i in AGENTS[:-1]] + [
                "leader",
                "netem",
                "adversary",
                "recorder",
                "dashboard",
                "zenoh",
            ]
            assert all(h[s_] == "running/healthy" for s_ in alive), h
            assert h["agent-6"].startswith("exited"), h
            t_end = st["t"]

        # down: SIGTERM to every container, the recorder finishes its file
        t = time.monotonic()
        proj.compose("down", "--timeout", "60", timeout=240)
        say(f"compose down in {time.monotonic() - t:.0f} s")
        sh(
            [
                "docker",
                "run",
                "--rm",
                "--user",
                "0",
                "-v",
                f"{proj.volume()}:/data:ro",
                "-v",
                f"{tmp}:/out",
                "--entrypoint",
                "cp",
                image,
                f"/data/{RUN}.mcap",
                "/out/run.mcap",
            ]
        )
        _check_recording(tmp / "run.mcap", t_attack, t_end, rate)
    finally:
        if os.environ.get("PHALANX_TEST_KEEP") != "1":
            proj.compose("down", "-v", "--remove-orphans", "--timeout", "10", timeout=240, check=False)
        shutil.rmtree(tmp, ignore_errors=True)


def _fmt(series: list[tuple[float, float]], every: float = 2.0) -> str:
    out, next_t = [], -1e9
    for t, e in series:
        if t >= next_t:
            out.append(f"E({t:.1f})={e:.3g}")
            next_t = t + every
    return " ".join(out)


def _status_summary(path: Path) -> dict[str, str]:
    """role/id -> deadline-miss ratio, fallback ticks and p99 latencies from the last status message."""
    from mcap.reader import make_reader

    last: dict[str, dict] = {}
    with path.open("rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            if "/status/" in channel.topic and not channel.topic.endswith("/up/0"):
                try:
                    last[channel.topic.split("/status/", 1)[1]] = json.loads(message.data)
                except ValueError:
                    pass
    out = {}
    for who, m in sorted(last.items()):
        st, c = m.get("stats", {}), m.get("counters", {})
        parts = []
        if "ticks" in st:
            parts.append(f"miss {st.get('deadline_misses', 0) / max(st['ticks'], 1):.1%}")
        if "fallback_ticks" in c:
            parts.append(f"fallback {c['fallback_ticks']}")
        for k, v in st.items():
            if k.endswith("p99_ms"):
                parts.append(f"{k[:-7]} p99 {v:.0f} ms")
        out[who] = ", ".join(parts)
    return out


def _max_miss_ratio(path: Path) -> float:
    """The largest deadline-miss ratio any agent reported in its last status message."""
    from mcap.reader import make_reader

    last: dict[str, dict] = {}
    with path.open("rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            if "/status/agent/" in channel.topic:
                try:
                    last[channel.topic] = json.loads(message.data)
                except ValueError:
                    pass
    ratios = [
        m.get("stats", {}).get("deadline_misses", 0) / max(m.get("stats", {}).get("ticks", 0), 1) for m in last.values()
    ]
    return max(ratios, default=1.0)


def _check_recording(path: Path, t_attack: float, t_end: float, rate: float) -> None:
    """The recording was finalized (summary, index) and its E(t) converges as in the realtime run."""
    from mcap.reader import make_reader

    size = path.stat().st_size
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()  # None for a file whose writer never finished
    assert summary is not None and summary.statistics is not None, "the recording has no summary: not finalized"
    topics = {ch.topic for ch in summary.channels.values()}
    total = summary.statistics.message_count
    say(f"recording {size / 1e6:.1f} MB, {total} messages on {len(topics)} topics")
    for i in AGENTS:
        assert f"phalanx/{RUN}/telemetry/{i}" in topics, f"no telemetry of agent {i}: {sorted(topics)}"

    # how the processes kept time (realtime on a shared 2-core box misses deadlines under load)
    health = _status_summary(path)
    say(f"process status at the end: {health}")

    # E(t) from the recording (phalanx report) against the reference at the same dt, as the
    # realtime run is judged (tests/test_processes.py): Case 1, ramps on every sensor from t = 0.
    out = path.with_suffix(".json")
    p = subprocess.run(
        [sys.executable, "-m", "phalanx", "report", str(path), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    j = json.loads(out.read_text())
    pts = [(t, e) for t, e in zip(j["times"], j["E"], strict=True) if e is not None and math.isfinite(e) and t <= t_end]
    assert pts, "no E(t) in the recording"
    say(f"recorded E(t): {_fmt(pts)}")
    t_first = pts[0][0]
    assert t_first < 2.0, f"the swarm joined late: first complete sample at t = {t_first:.2f} s"

    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    dt = 1.0 / round(rate)  # the router picks whole Hz
    ref = simulate(design(load_scenario("paper-case1")), duration_s=20.0, dt=dt, sample_s=max(0.01, dt))
    assert abs(pts[0][1] - ref.E[0]) <= 1e-6 * ref.E[0], "the recorded run did not start from the scenario's state"
    # judged always: with the time-triggered network the containers keep their 10 ms deadlines
    # here (~2 % misses measured); the misses are reported beside the verdict
    miss = _max_miss_ratio(path)
    say(f"largest agent deadline-miss ratio: {miss:.1%}")
    win = [e for t, e in pts if 18.0 <= t <= 20.0]
    ref_win = [e for t, e in zip(ref.times, ref.E, strict=True) if 18.0 <= t <= 20.0]
    # the run's own sample grid over the window (the report's times: a sample is missing when some
    # agent's telemetry of it is): most of it must be there, however many ticks a second held
    grid = [t for t in j["times"] if 18.0 <= t <= 20.0]
    assert len(grid) >= 5 and len(win) >= 0.8 * len(grid), f"samples in t = 18..20 s: {len(win)} of {len(grid)}"
    got, want = sum(win) / len(win), sum(ref_win) / len(ref_win)
    say(
        f"mean E over t = 18..20 s: {got:.3g} (reference {want:.3g}); E(0) = {pts[0][1]:.3g} (reference {ref.E[0]:.3g})"
    )
    assert abs(got - want) <= 0.2 * want, (
        f"E(18..20) = {got:.3g} is not the reference's {want:.3g} within 20 % (agents missed up to {miss:.0%} of "
        f"their deadlines; process status: {health})"
    )
    after = [e for t, e in pts if t_attack + 1.0 <= t]
    assert after and max(after) < 3.0, f"E blew up under the REST attack: {max(after or [math.nan]):.3g} ({health})"
    say(f"after the REST attack: E in {min(after):.3g}..{max(after):.3g}")

    _check_kill(j, t_end)


def _check_kill(j: dict, t_end: float) -> None:
    # after the kill the other agents' telemetry goes on to the end of the run
    times = j["times"]
    for i in AGENTS[:-1]:
        seen = [t for t, v in zip(times, j["tracking_error"][str(i)], strict=True) if v and v[0] is not None]
        assert seen and seen[-1] >= t_end - 2.0, (
            f"agent {i}'s telemetry stops at {seen[-1:]} (run went to {t_end:.1f} s)"
        )
