"""The key table of phalanx/core/acl.py, the Zenoh policy generated from it, and the denial log.

Checked against the issue's ownership rules written out here by hand, against Zenoh's own key
expression algebra and config parser, and (the denial parser) against log lines in the exact format
eclipse-zenoh 1.10 writes.
"""

from __future__ import annotations

import io
import itertools
import json
from pathlib import Path

import pytest

from phalanx.core import acl, wire

ROOT = Path(__file__).resolve().parents[1]
IDS = acl.identities([1, 2, 3, 4, 5, 6], [0])


def _k(*parts: str) -> str:
    return "/".join(["phalanx", "*", *parts])


def test_each_role_puts_only_what_it_owns():
    """The issue's rules: agent i its own sensor, estimate, telemetry, status, published; the
    adversary measured/* and attack/*; netem net/* and netem/topology; nobody else those."""
    g = {n: acl.grant(n) for n in IDS}
    assert set(g["agent-2"].put) == {
        _k("sensor", "2"),
        _k("estimate", "2"),
        _k("telemetry", "2"),
        _k("status", "agent", "2"),
        _k("published", "agent", "2"),
    }
    assert g["agent-2"].token == (_k("alive", "agent", "2"),)
    assert set(g["agent-2"].subscribe) == {_k("measured", "2"), _k("net", "2"), _k("epoch")}
    assert {_k("measured", "*"), _k("attack", "*")} <= set(g["adversary"].put)
    assert {_k("net", "*"), _k("netem", "topology")} <= set(g["netem"].put)
    assert g["leader-0"].put[0] == _k("leader", "0")
    assert g["dashboard"].put == () and g["recorder"].put == () and g["client"].put == ()
    # no two identities (but the relaying router and the replayer of its own runs) share a put key
    writers = [n for n in IDS if n not in ("router", "replay")]
    for a, b in itertools.combinations(writers, 2):
        for pa, pb in itertools.product(g[a].put, g[b].put):
            assert not acl.intersects(pa, pb), (a, pa, b, pb)
    # the replayer writes under replay-<n> runs only
    assert any(acl.intersects(p, "phalanx/replay-3/measured/2") for p in g["replay"].put)
    assert not any(acl.intersects(p, "phalanx/default/measured/2") for p in g["replay"].put)


def test_only_dashboard_up_and_client_query_ctl():
    askers = {n for n in IDS if any(acl.intersects(q, "phalanx/r/ctl/adversary") for q in acl.grant(n).query)}
    assert askers == {"dashboard", "up", "client", "router"}
    owners = {n: [q for q in acl.grant(n).queryable if not acl.grant(n).relay] for n in IDS}
    assert owners["adversary"] == [_k("ctl", "adversary")] and owners["netem"] == [_k("ctl", "netem")]
    assert owners["up"] == [_k("ctl", "up")]  # faults by command (phalanx.cli.faults)
    assert all(not q for n, q in owners.items() if n not in ("adversary", "netem", "replay", "up"))
    fault_askers = {n for n in IDS if any(acl.intersects(q, "phalanx/r/ctl/up") for q in acl.grant(n).query)}
    assert fault_askers == {"dashboard", "client", "router"}


def test_intersects_agrees_with_zenoh():
    zenoh = pytest.importorskip("zenoh")
    pats = sorted(
        {
            k
            for n in IDS
            for g in [acl.grant(n)]
            for k in g.put + g.subscribe + g.queryable + g.query + g.token + g.liveliness_subscribe + g.liveliness_query
        }
    )
    pats += [
        "phalanx/default/measured/2",
        "phalanx/replay-1/sensor/1",
        "phalanx/replay-1/**",
        "phalanx/x/alive/replay/0",
        "phalanx/replay-$*/status/**",
        "phalanx/re$*/ctl/replay",
        "phalanx/**",
    ]
    n = 0
    for a, b in itertools.product(pats, pats):
        want = zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))
        assert acl.intersects(a, b) == want, (a, b, want)
        n += 1
    assert n > 1000


def test_policy_shape_and_zenoh_accepts_it():
    zenoh = pytest.importorskip("zenoh")
    pol = acl.zenoh_acl(IDS)
    assert pol["enabled"] is True and pol["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in pol["subjects"]] == [[n] for n in IDS]
    rule_ids = [r["id"] for r in pol["rules"]]
    assert len(rule_ids) == len(set(rule_ids))
    assert {p["subjects"][0] for p in pol["policies"]} == set(IDS)
    assert all(r["messages"][0] in acl.MESSAGES for r in pol["rules"])
    assert not any("delete" in r["messages"] for r in pol["rules"])
    # the egress declarations to agent-1: the recorder's ** goes out, agent 2's measured/2 does not
    rules = {r.id: r for r in acl.acl_rules(IDS)["agent-1"]}
    assert _k("**") in rules["agent-1:egress:declare_subscriber"].key_exprs
    assert _k("measured", "2") in rules["agent-1:egress:declare_subscriber:deny"].key_exprs
    # Zenoh parses it (a policy it rejects makes zenoh.open fail: "Access control not enabled")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("access_control", json.dumps(pol))
    with zenoh.open(cfg):
        pass


def test_table_rows_build_their_shown_keys():
    for ch in acl.CHANNELS:
        assert acl.shown_key(ch) == ch.shown, ch.shown
    table = acl.key_table_markdown()
    assert table.splitlines()[0] == "| key | written by | read by | message |"
    assert len(table.splitlines()) == 2 + len(acl.CHANNELS)
    assert "| `measured/<i>` | adversary | agent i, recorder," in table


def test_readme_key_table_is_generated():
    """The README's "Who publishes what" table is the one phalanx/core/acl.py generates."""
    readme = (ROOT / "README.md").read_text()
    assert acl.key_table_markdown() in readme


def test_identities():
    assert acl.identity("agent", 3) == "agent-3" and acl.identity("netem") == "netem"
    assert acl.parse_identity("leader-7") == ("leader", "7")
    for bad in ("agent", "netem-1", "agent-x", "mallory"):
        with pytest.raises(ValueError):
            acl.parse_identity(bad)
    assert IDS[:7] == ["agent-1", "agent-2", "agent-3", "agent-4", "agent-5", "agent-6", "leader-0"]


def test_keys_come_from_wire():
    """Every ACL key is a wire key with the run made a wildcard (one definition of the keys)."""
    g = acl.grant("agent-4")
    assert g.put[0] == wire.sensor_key("RUN", 4).replace("/RUN/", "/*/")


# --------------------------------------------------------------------------------------------
# The denial log, on lines in eclipse-zenoh 1.10's format

ACL = "zenoh::net::routing::interceptor::access_control"
Z = (
    f"\x1b[2m2026-12-16T05:38:49.941238Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-1 ThreadId(10) \x1b[2m{ACL}\x1b[0m"
    "\x1b[2m:\x1b[0m "
)
ZID = "96db63d42b77091fee053b20c6e14d9"
SUBJ = f"Interface(lo)+CertCommonName(agent-1)+Transport(Tls)+{ZID}"


def _line(msg: str, thread: int = 10, level: str = "TRACE", target: str = ACL) -> str:
    return f"2026-12-16T05:38:49.941238Z {level} rx-1 ThreadId({thread:02d}) {target}: {msg}"


def test_denial_parser():
    from phalanx.shell.secure import Denial, DenialParser

    p = DenialParser()
    k = "phalanx/r/estimate/2"
    # the cache computation of a key: not denials
    assert p.feed(_line(f"ACL (ingress): caching permissions for `{k}` ...")) is None
    assert p.feed(_line(f"{ZID} on {SUBJ} is unauthorized to Query (ingress) on {k}")) is None
    assert p.feed(_line(f"{ZID} on {SUBJ} is unauthorized to Put (ingress) on {k}")) is None
    # a message on the cached key: a denial, named by the common name seen before
    assert p.feed(_line(f"Using cached result: {ZID} is unauthorized to Put (ingress) on {k}")) == Denial(
        "Put", "ingress", k, "agent-1"
    )
    assert p.feed(_line(f"Using cached result: {ZID} is authorized to Put (ingress) on {k}")) is None
    # an uncached decision (a put without a declared publisher), with ANSI colours
    got = p.feed(Z + f"{ZID} on {SUBJ} is unauthorized to Put (ingress) on phalanx/r/measured/2")
    assert got == Denial("Put", "ingress", "phalanx/r/measured/2", "agent-1")
    assert p.feed(_line(f"{ZID} on {SUBJ} is unauthorized to Declare Subscriber (egress) on {k}")).flow == "egress"
    # a cache computation on another thread does not hide this thread's denial
    assert p.feed(_line("ACL (ingress): caching permissions for `x/y` ...", thread=11)) is None
    assert isinstance(p.feed(_line(f"{ZID} on {SUBJ} is unauthorized to Put (ingress) on x/y", thread=12)), Denial)
    # TLS: a refused handshake, and the note that names are not verified (swallowed)
    tls = "zenoh_link_tls::unicast"
    assert (
        p.feed(_line("peer sent no certificates. Hint: increase the system open file limit.", level="WARN", target=tls))
        == "peer sent no certificates"
    )
    assert p.feed(_line("Skipping name verification of TLS server", level="WARN", target=tls)) is True
    assert p.feed("some other line") is None
    assert p.feed(_line("Access control is enabled", level="DEBUG")) is None


def test_denial_log_rate_limits_per_key(monkeypatch):
    from phalanx.shell import secure

    clock = [100.0]
    monkeypatch.setattr(secure.time, "monotonic", lambda: clock[0])
    out = io.StringIO()
    log = secure.DenialLog("netem", out=out)
    counters: dict[str, int] = {}
    log.count_into(counters)
    deny = _line(f"{ZID} on {SUBJ} is unauthorized to Put (ingress) on phalanx/r/estimate/2")
    other = _line(f"{ZID} on {SUBJ} is unauthorized to Put (ingress) on phalanx/r/estimate/3")
    for _ in range(50):
        assert log.line(deny)
    assert log.line(other)
    clock[0] += 1.01
    assert log.line(deny)
    lines = out.getvalue().splitlines()
    assert lines == [
        "[netem] access control: denied Put on phalanx/r/estimate/2 from agent-1",
        "[netem] access control: denied Put on phalanx/r/estimate/3 from agent-1",
        "[netem] access control: denied Put on phalanx/r/estimate/2 from agent-1 (+49 more since last report)",
    ]
    assert counters["acl_denied"] == 52 and counters["acl_withheld"] == 0
    assert log.line(_line(f"{ZID} on {SUBJ} is unauthorized to Put (egress) on phalanx/r/leader/0"))
    assert counters["acl_withheld"] == 1 and len(out.getvalue().splitlines()) == 3  # counted, not logged


_CAPTURE_PROBE = r"""
import os, subprocess, sys, tempfile, time
result, out = os.dup(1), tempfile.TemporaryFile()
os.dup2(out.fileno(), 1)  # the "real stdout" the capture passes other lines on to
from phalanx.shell import secure
secure.ROTATE_BYTES = 32 << 10
real = secure._capture_fd1(secure.DenialLog("t", out=sys.stderr))
# Zenoh's appends race the reader: make one land in the worst instant, every time the reader
# empties (truncates) or replaces (dup2) the file it reads
raced, _dup2, _truncate = [], os.dup2, os.ftruncate
def land(fd):
    raced.append(b"line r%d" % len(raced))
    os.write(fd, raced[-1] + b"\n")
def dup2(fd, fd2):
    old = os.dup(fd2)
    _dup2(fd, fd2)
    land(old)  # a write that began on the old file before dup2 returned
    os.close(old)
def ftruncate(fd, n):
    land(fd)  # a write after the reader's last read
    _truncate(fd, n)
os.dup2, os.ftruncate = dup2, ftruncate
# a writer outside this interpreter, as Zenoh's threads are; it opens this process's fd 1 afresh
# for every line, as an in-process write(1, ...) follows a rotation
n = int(sys.argv[1])
child = f'''import os
for i in range({n}):
    fd = os.open("/proc/{os.getpid()}/fd/1", os.O_WRONLY | os.O_APPEND)
    os.write(fd, b"line %d\\n" % i)
    os.close(fd)
'''
subprocess.run([sys.executable, "-c", child], check=True)
time.sleep(3 * secure.TAIL_S + 0.5)
out.seek(0)
got = [ln for ln in out.read().split(b"\n") if ln.startswith(b"line ")]
os.write(result, b"%d %d %d" % (len(set(got)), len(got), len(raced)))
"""


def test_zenoh_log_capture_loses_no_line():
    """Every line Zenoh writes reaches the denial parser or the real stdout, once, also when a write
    lands in the instant the reader empties or replaces its file. A lost line is not only a lost
    count: losing a cache computation's "caching permissions" line makes its decisions look like
    denials (a healthy secure swarm reported "denied Query on .../alive/agent/2 from agent-2"). The
    capture once truncated the file after each read, which lost exactly such writes."""
    import subprocess
    import sys

    lines = 60_000
    r = subprocess.run(
        [sys.executable, "-c", _CAPTURE_PROBE, str(lines)], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    distinct, total, raced = map(int, r.stdout.split())
    assert raced > 0  # the race was run: the reader rotated (or truncated) at least once
    assert (distinct, total) == (lines + raced, lines + raced)
