"""Who owns which key: the one definition behind the README's key table and the Zenoh access-control
policy of ``--secure``.

:data:`CHANNELS` lists every key of a run (built with the key functions of :mod:`phalanx.core.wire`)
with the roles that write it (put, declare the queryable, hold the liveliness token) and the roles
that read it (subscribe, query, watch the tokens), each either for *its own* index (agent i writes
``sensor/i``) or for *all* of them (the adversary reads ``sensor/*``). :data:`ROLES` adds what is
not a row: the recorder and the ``client`` identity read every key, the replayer writes every key of
a ``replay-*`` run, the router relays everything.

From it:

- :func:`grants` — per process identity (``agent-3``, ``netem``, ...) the key expressions it may
  put, subscribe to, declare queryables and liveliness tokens on, query and watch;
- :func:`zenoh_acl` — the Zenoh 1.x ``access_control`` object: default deny, one subject per
  identity (by the certificate common name), and for each identity the rules of both flows:
  *ingress* (what a node accepts from it) and *egress* (what a node sends it);
- :func:`key_table_markdown` — the README's "Who publishes what" table.

Key expressions hold for every run id (``phalanx/*/...``): the identities are the security
boundary, not the runs. Pure: no Zenoh, no I/O.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

from phalanx.core import wire

Scope = Literal["own", "all"]
Kind = Literal["data", "queryable", "liveliness"]
OWN: Scope = "own"
ALL: Scope = "all"

_RUN = "RUN"  # stands for the run segment while a key function builds a key
_SHOWN_RUN = "<run>"

# Zenoh 1.x ACL message types (zenoh/src/net/routing/interceptor/access_control.rs): "delete" is
# never granted (no Phalanx process deletes).
MESSAGES = (
    "put",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)

KeyFn = Callable[[str, str, str], str]  # (run, role, ident) -> key expression


def _any_run(key: str, run_pattern: str = "*") -> str:
    """A key built for the placeholder run, for every run matching ``run_pattern``."""
    prefix = f"{wire.ROOT}/{_RUN}"
    if not (key == prefix or key.startswith(prefix + "/")):
        raise ValueError(f"not a key of the placeholder run: {key}")
    return f"{wire.ROOT}/{run_pattern}" + key[len(prefix) :]


@dataclass(frozen=True)
class Channel:
    """One row of the key table.

    ``key(run, role, ident)`` builds the key of one writer (``ident`` is the writer's own index, or
    ``*`` for all of them); ``every`` builds the pattern that covers the row for a reader of all
    (``None``: ``key`` with ``ident = '*'``). ``writers``/``readers`` map a role to its scope.
    """

    shown: str
    kind: Kind
    key: KeyFn
    writers: tuple[tuple[str, Scope], ...]
    readers: tuple[tuple[str, Scope], ...]
    message: str
    every: Callable[[str], str] | None = None
    writer_note: str = ""
    reader_note: str = ""

    def pattern(self, run: str, role: str, ident: str, scope: Scope) -> str:
        if scope == ALL:
            return self.every(run) if self.every is not None else self.key(run, role, "*")
        return self.key(run, role, ident)


@dataclass(frozen=True)
class Role:
    """A kind of process. ``indexed``: one identity per id (``agent-<i>``); ``reads_all``: subscribes
    to every key of a run; ``writes_all_in``: puts every key of the runs matching this pattern (the
    replayer); ``relay``: forwards everything (a Zenoh router)."""

    name: str
    shown: str
    shown_all: str = ""
    indexed: bool = False
    reads_all: bool = False
    writes_all_in: str = ""
    run_pattern: str = "*"
    relay: bool = False
    liveliness_queries: tuple[Callable[[str], str], ...] = ()
    note: str = ""


def _status_every(run: str) -> str:
    return wire.key(run, "status", "**")


def _alive_every(run: str) -> str:
    return wire.key(run, "alive", "**")


def _published_every(run: str) -> str:
    return wire.key(run, "published", "**")


ROLES: dict[str, Role] = {
    r.name: r
    for r in (
        Role("agent", "agent i", "agents", indexed=True, note="one follower (`python -m agents --id i`)"),
        Role("leader", "leader k", "leaders", indexed=True, note="one leader (`python -m leader --id k`)"),
        Role("netem", "netem", note="the network emulator"),
        Role("adversary", "adversary", note="the FDI adversary"),
        Role("dashboard", "dashboard", note="the dashboard and REST API"),
        Role("recorder", "recorder", reads_all=True, note="the MCAP recorder: subscribes to every key of its run"),
        Role("up", "`phalanx up`", note="the supervisor and seed peer of `phalanx up`"),
        Role(
            "replay",
            "replay",
            writes_all_in="replay-$*",
            run_pattern="replay-$*",
            liveliness_queries=(lambda run: wire.key(run, "alive", "replay", "**"),),
            note="`phalanx replay`: republishes a recording under a `replay-<n>` run of its own",
        ),
        Role(
            "foxglove",
            "Foxglove bridge",
            note="`phalanx foxglove`: the run as Foxglove channels (it may not query "
            "ctl/adversary under --secure: command-started attacks show without "
            "their parameters)",
        ),
        Role(
            "client",
            "`client` (tools, tests)",
            reads_all=True,
            liveliness_queries=(lambda run: wire.key(run, "alive", "**"),),
            note="tools and tests: read everything, send commands",
        ),
        Role(
            "router",
            "`phalanx-zenoh-router`",
            relay=True,
            note="a Zenoh router: relays every message, publishes the realtime epoch",
        ),
    )
}

_EVERY_PROCESS = (("agent", OWN), ("leader", OWN), ("netem", OWN), ("adversary", OWN))


CHANNELS: tuple[Channel, ...] = (
    Channel(
        "sensor/<i>",
        "data",
        lambda r, role, i: wire.sensor_key(r, i),
        writers=(("agent", OWN),),
        readers=(("adversary", ALL),),
        message="`SensorMsg` y_i(t_k) as its sensor reads it (+ noise with `sensor_noise`)",
        writer_note=' (its plant: the "hardware")',
    ),
    Channel(
        "measured/<i>",
        "data",
        lambda r, role, i: wire.measured_key(r, i),
        writers=(("adversary", ALL),),
        readers=(("agent", OWN),),
        message="`MeasuredMsg` y^c_i = y_i + φ_i y^a_i",
    ),
    Channel(
        "attack/<i>",
        "data",
        lambda r, role, i: wire.attack_key(r, i),
        writers=(("adversary", ALL),),
        readers=(("dashboard", ALL), ("up", ALL), ("foxglove", ALL)),
        message="`AttackMsg` the true injected y^a_i (evaluation only), on the `--sample` grid and at every change",
    ),
    Channel(
        "estimate/<i>",
        "data",
        lambda r, role, i: wire.estimate_key(r, i),
        writers=(("agent", OWN),),
        readers=(("netem", ALL),),
        message="`EstimateMsg` ζ_i",
        writer_note=" (realtime: tick k + 1's as soon as tick k is computed)",
    ),
    Channel(
        "leader/<k>",
        "data",
        lambda r, role, k: wire.leader_key(r, k),
        writers=(("leader", OWN),),
        readers=(("netem", ALL), ("dashboard", ALL), ("up", ALL), ("foxglove", ALL)),
        message="`LeaderMsg` x_k, y_k",
    ),
    Channel(
        "net/<i>",
        "data",
        lambda r, role, i: wire.delivery_key(r, i),
        writers=(("netem", ALL),),
        readers=(("agent", OWN),),
        message="`DeliveryMsg` the ζ_j and x_k agent i may hear under σ(t_k), after loss/delay",
    ),
    Channel(
        "netem/topology",
        "data",
        lambda r, role, i: wire.topology_key(r),
        writers=(("netem", ALL),),
        readers=(("dashboard", ALL), ("up", ALL), ("foxglove", ALL), ("leader", ALL)),
        message="`TopologyMsg` active graph, per-edge delivered/dropped counters",
        reader_note=' (leaders in lockstep: "tick k done")',
    ),
    Channel(
        "telemetry/<i>",
        "data",
        lambda r, role, i: wire.telemetry_key(r, i),
        writers=(("agent", OWN),),
        readers=(("dashboard", ALL), ("up", ALL), ("foxglove", ALL)),
        message="`TelemetryMsg` y, y_h, e, ζ error, x̂, ŷ^a, ε̂, u, counters, fallback, the detector's alarms",
        writer_note=", on the `--sample` grid",
        reader_note=" (`--json`)",
    ),
    Channel(
        "status/<role>/<id>",
        "data",
        lambda r, role, i: wire.status_key(r, role, i),
        writers=(*_EVERY_PROCESS, ("replay", OWN)),
        readers=(("dashboard", ALL), ("up", ALL), ("foxglove", ALL)),
        message="`StatusMsg` tick, counters, deadline misses, latencies, access-control denials",
        every=_status_every,
    ),
    Channel(
        "epoch",
        "data",
        lambda r, role, i: wire.epoch_key(r),
        writers=(("up", ALL), ("router", ALL)),
        readers=(("agent", ALL), ("leader", ALL), ("netem", ALL), ("adversary", ALL)),
        message="`EpochMsg` the realtime run's epoch, rate and dt (and `--rate auto`'s probe result)",
        reader_note=" (realtime)",
    ),
    Channel(
        "published/<role>/<id>",
        "data",
        lambda r, role, i: wire.published_key(r, role, i),
        writers=_EVERY_PROCESS,
        readers=(("foxglove", ALL),),
        every=_published_every,
        message="`PublishedMsg` its per-key put counts, once, as it stops (a recording's counts are checked "
        "against them)",
    ),
    Channel(
        "ctl/adversary",
        "queryable",
        lambda r, role, i: wire.control_key(r, "adversary"),
        writers=(("adversary", ALL),),
        readers=(("dashboard", ALL), ("up", ALL), ("client", ALL)),
        message="queryable: `AdversaryCommand` → `CommandReply`",
        reader_note="",
    ),
    Channel(
        "ctl/netem",
        "queryable",
        lambda r, role, i: wire.control_key(r, "netem"),
        writers=(("netem", ALL),),
        readers=(("dashboard", ALL), ("up", ALL), ("client", ALL)),
        message="queryable: `NetemCommand` → `CommandReply`",
    ),
    Channel(
        "ctl/replay",
        "queryable",
        lambda r, role, i: wire.control_key(r, "replay"),
        writers=(("replay", ALL),),
        readers=(("dashboard", ALL), ("up", ALL), ("client", ALL)),
        message="queryable: replay ops (pause, resume, step, seek, speed) → `CommandReply`",
    ),
    Channel(
        "ctl/up",
        "queryable",
        lambda r, role, i: wire.control_key(r, "up"),
        writers=(("up", ALL),),
        readers=(("dashboard", ALL), ("client", ALL)),
        message="queryable: `FaultCommand` (kill, pause, resume, restart a process; list) → `CommandReply`",
    ),
    Channel(
        "faults",
        "data",
        lambda r, role, i: wire.fault_key(r),
        writers=(("up", ALL),),
        readers=(("dashboard", ALL), ("foxglove", ALL)),
        message="`FaultMsg` a fault injected by command, or a process that died, and what was done",
    ),
    Channel(
        "alive/<role>/<id>",
        "liveliness",
        lambda r, role, i: wire.alive_key(r, role, i),
        writers=(*_EVERY_PROCESS, ("up", OWN), ("recorder", OWN), ("replay", OWN), ("foxglove", OWN), ("router", OWN)),
        readers=(
            *((n, ALL) for n, _ in _EVERY_PROCESS),
            ("up", ALL),
            ("dashboard", ALL),
            ("recorder", ALL),
            ("foxglove", ALL),
            ("client", ALL),
        ),
        message="liveliness token: who is connected (only the holder of that identity's certificate can declare it)",
        every=_alive_every,
    ),
)


# --------------------------------------------------------------------------------------------
# Identities


def identity(role: str, ident: int | str = 0) -> str:
    """The certificate common name of a process: ``agent-3``, ``leader-0``, ``netem``, ..."""
    r = ROLES.get(role)
    if r is None:
        raise ValueError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
    return f"{role}-{ident}" if r.indexed else role


def parse_identity(name: str) -> tuple[str, str]:
    """``agent-3`` -> ("agent", "3"); ``netem`` -> ("netem", "0")."""
    role, sep, ident = name.partition("-")
    r = ROLES.get(role)
    if r is None or r.indexed != bool(sep) or (sep and not ident.isdigit()):
        raise ValueError(f"not a Phalanx identity: {name!r}")
    return role, ident if sep else "0"


def identities(follower_ids: Iterable[int], leader_ids: Iterable[int]) -> list[str]:
    """Every identity of a scenario: one per follower and leader, one per other role."""
    out = [identity("agent", i) for i in follower_ids] + [identity("leader", k) for k in leader_ids]
    return out + [n for n, r in ROLES.items() if not r.indexed]


# --------------------------------------------------------------------------------------------
# Grants


@dataclass(frozen=True)
class Grant:
    """What one identity may do, as Zenoh key expressions valid for every run."""

    name: str
    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    queryable: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    liveliness_subscribe: tuple[str, ...] = ()
    liveliness_query: tuple[str, ...] = ()
    relay: bool = False

    def reads_liveliness(self) -> tuple[str, ...]:
        return _unique(self.liveliness_subscribe + self.liveliness_query)


def _unique(keys: Iterable[str]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(keys))


def grant(name: str) -> Grant:
    """The grant of one identity (``agent-3``), from :data:`CHANNELS` and :data:`ROLES`."""
    role, ident = parse_identity(name)
    r = ROLES[role]
    if r.relay:
        every = (f"{wire.ROOT}/**",)
        return Grant(name, every, every, every, every, every, every, every, relay=True)
    out: dict[str, list[str]] = {
        m: [] for m in ("put", "subscribe", "queryable", "query", "token", "liveliness_subscribe", "liveliness_query")
    }
    write_slot = {"data": "put", "queryable": "queryable", "liveliness": "token"}
    read_slot = {"data": "subscribe", "queryable": "query", "liveliness": "liveliness_subscribe"}
    for ch in CHANNELS:
        for who, scope in ch.writers:
            if who == role:
                out[write_slot[ch.kind]].append(_any_run(ch.pattern(_RUN, role, ident, scope), r.run_pattern))
        for who, scope in ch.readers:
            if who == role:
                out[read_slot[ch.kind]].append(_any_run(ch.pattern(_RUN, role, ident, scope)))
    if r.reads_all:
        out["subscribe"].append(_any_run(wire.all_keys(_RUN)))
    if r.writes_all_in:
        out["put"].append(_any_run(wire.all_keys(_RUN), r.writes_all_in))
    out["liveliness_query"] += [_any_run(f(_RUN)) for f in r.liveliness_queries]
    return Grant(
        name,
        put=_unique(out["put"]),
        subscribe=_unique(out["subscribe"]),
        queryable=_unique(out["queryable"]),
        query=_unique(out["query"]),
        token=_unique(out["token"]),
        liveliness_subscribe=_unique(out["liveliness_subscribe"]),
        liveliness_query=_unique(out["liveliness_query"]),
    )


def grants(names: Iterable[str]) -> list[Grant]:
    return [grant(n) for n in names]


# --------------------------------------------------------------------------------------------
# Key-expression intersection (the subset Phalanx uses: chunks, *, **, and $* inside a chunk)


def _chunk_re(chunk: str) -> re.Pattern[str]:
    return re.compile("^" + ".*".join(re.escape(p) for p in chunk.split("$*")) + "$")


def _chunks_meet(a: str, b: str) -> bool:
    if a == "*" or b == "*" or a == b:
        return True
    if "$*" in a and "$*" not in b:
        return bool(_chunk_re(a).match(b))
    if "$*" in b and "$*" not in a:
        return bool(_chunk_re(b).match(a))
    if "$*" in a and "$*" in b:  # both patterns: they meet if their fixed ends agree
        pa, pb = a.split("$*"), b.split("$*")
        head = min(len(pa[0]), len(pb[0]))
        tail = min(len(pa[-1]), len(pb[-1]))
        return pa[0][:head] == pb[0][:head] and (tail == 0 or pa[-1][-tail:] == pb[-1][-tail:])
    return False


def intersects(a: str, b: str) -> bool:
    """Whether two key expressions match a common key (Zenoh's ``KeyExpr.intersects``)."""
    return _meet(a.split("/"), b.split("/"))


def _meet(a: list[str], b: list[str]) -> bool:
    if not a or not b:
        return (not a or a == ["**"]) and (not b or b == ["**"])
    if a[0] == "**":
        return _meet(a[1:], b) or _meet(a, b[1:])
    if b[0] == "**":
        return _meet(a, b[1:]) or _meet(a[1:], b)
    return _chunks_meet(a[0], b[0]) and _meet(a[1:], b[1:])


# --------------------------------------------------------------------------------------------
# The Zenoh access-control policy


@dataclass(frozen=True)
class AclRule:
    id: str
    flow: Literal["ingress", "egress"]
    message: str
    key_exprs: tuple[str, ...]
    permission: Literal["allow", "deny"] = "allow"


@dataclass
class _Acc:
    rules: list[AclRule] = field(default_factory=list)

    def add(
        self,
        who: str,
        flow: Literal["ingress", "egress"],
        message: str,
        keys: Iterable[str],
        permission: Literal["allow", "deny"] = "allow",
    ) -> None:
        keys = _unique(keys)
        if keys:
            tag = "" if permission == "allow" else ":deny"
            self.rules.append(AclRule(f"{who}:{flow}:{message}{tag}", flow, message, keys, permission))

    def declarations(self, who: str, message: str, patterns: tuple[str, ...], mine: tuple[str, ...]) -> None:
        """Egress declarations: allow those that meet ``mine``, deny the others. Zenoh allows a
        declaration when an allow rule *includes* its key, so the recorder's ``**`` would let every
        narrower one through; a deny rule wins over an allow rule."""
        meet = [p for p in patterns if any(intersects(p, m) for m in mine)]
        self.add(who, "egress", message, meet)
        if meet:
            self.add(who, "egress", message, [p for p in patterns if p not in meet], "deny")


def acl_rules(names: Iterable[str]) -> dict[str, list[AclRule]]:
    """Per identity, the rules a node applies to its link with that identity.

    Ingress (what the node accepts from it): its puts, subscriptions, queryables, queries, replies
    (on its own queryables), tokens, liveliness subscriptions and queries. Egress (what the node sends
    it): puts on what it reads, queries to its queryables, replies to its queries, tokens it may
    watch, and the declarations it needs to send what it writes: the subscriptions of any identity
    that meet its puts, the queryables that meet its queries, the liveliness interests that meet its
    tokens (the other declarations are denied explicitly, see :meth:`_Acc.declarations`).
    """
    gs = grants(names)
    all_subs = _unique(k for g in gs if not g.relay for k in g.subscribe)
    all_qbls = _unique(k for g in gs if not g.relay for k in g.queryable)
    all_live_subs = _unique(k for g in gs if not g.relay for k in g.liveliness_subscribe)
    all_live_queries = _unique(k for g in gs if not g.relay for k in g.liveliness_query)

    out: dict[str, list[AclRule]] = {}
    for g in gs:
        acc = _Acc()
        if g.relay:
            for flow in ("ingress", "egress"):
                for m in MESSAGES:
                    acc.add(g.name, flow, m, g.put)
            out[g.name] = acc.rules
            continue
        acc.add(g.name, "ingress", "put", g.put)
        acc.add(g.name, "ingress", "declare_subscriber", g.subscribe)
        acc.add(g.name, "ingress", "declare_queryable", g.queryable)
        acc.add(g.name, "ingress", "query", g.query)
        acc.add(g.name, "ingress", "reply", g.queryable)
        acc.add(g.name, "ingress", "liveliness_token", g.token)
        acc.add(g.name, "ingress", "declare_liveliness_subscriber", g.liveliness_subscribe)
        acc.add(g.name, "ingress", "liveliness_query", g.liveliness_query)
        acc.add(g.name, "egress", "put", g.subscribe)
        acc.add(g.name, "egress", "query", g.queryable)
        acc.add(g.name, "egress", "reply", g.query)
        acc.add(g.name, "egress", "liveliness_token", g.reads_liveliness())
        acc.declarations(g.name, "declare_subscriber", all_subs, g.put)
        acc.declarations(g.name, "declare_queryable", all_qbls, g.query)
        acc.declarations(g.name, "declare_liveliness_subscriber", all_live_subs, g.token)
        acc.declarations(g.name, "liveliness_query", all_live_queries, g.token)
        out[g.name] = acc.rules
    return out


def zenoh_acl(names: Iterable[str]) -> dict[str, Any]:
    """The Zenoh 1.x ``access_control`` config object for these identities: default deny, one subject
    per identity (certificate common name), one policy per identity with its ingress and egress
    rules. A link whose certificate names no identity matches no subject: everything is denied."""
    names = list(dict.fromkeys(names))
    per = acl_rules(names)
    rules = [
        {
            "id": r.id,
            "messages": [r.message],
            "flows": [r.flow],
            "permission": r.permission,
            "key_exprs": list(r.key_exprs),
        }
        for n in names
        for r in per[n]
    ]
    subjects = [{"id": n, "cert_common_names": [n]} for n in names]
    policies = [{"id": n, "rules": [r.id for r in per[n]], "subjects": [n]} for n in names if per[n]]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# --------------------------------------------------------------------------------------------
# The README table


def _who(pairs: tuple[tuple[str, Scope], ...], extra: Iterable[str] = ()) -> str:
    names = []
    for role, scope in pairs:
        r = ROLES[role]
        names.append(r.shown_all if (r.indexed and scope == ALL) else r.shown)
    return ", ".join(dict.fromkeys([*names, *extra]))


def key_table_markdown() -> str:
    """The README's "Who publishes what" table, from :data:`CHANNELS` and :data:`ROLES`."""
    readers_of_all = [r.shown for r in ROLES.values() if r.reads_all]
    lines = ["| key | written by | read by | message |", "|---|---|---|---|"]
    for ch in CHANNELS:
        extra = readers_of_all if ch.kind == "data" else []
        writers = _who(ch.writers) + ch.writer_note
        readers = _who(ch.readers, extra) + ch.reader_note
        lines.append(f"| `{ch.shown}` | {writers} | {readers} | {ch.message} |")
    return "\n".join(lines) + "\n"


def shown_key(ch: Channel) -> str:
    """What a channel's key function builds for placeholder indices (a check of ``shown``)."""
    placeholder = {"<i>": "<i>", "<k>": "<k>"}
    ident = next((p for p in placeholder if p in ch.shown), "<id>")
    built = ch.key(_SHOWN_RUN, "<role>", ident)
    return built.removeprefix(f"{wire.ROOT}/{_SHOWN_RUN}/")
