"""``--secure DIR``: Zenoh over mutual TLS with per-identity access control.

``DIR`` is what ``phalanx certs DIR`` wrote: ``ca.pem`` (the swarm's own CA), one
``<identity>.pem``/``<identity>.key`` per process identity (``agent-3``, ``netem``, ...; the
identity is the certificate's common name) and ``identities.json`` (the identities of the swarm,
public). With it a process

- uses TLS links only (``transport/link/protocols: ["tls"]``; every ``--connect``/``--listen``
  endpoint must be ``tls/...``), presents its own certificate on both sides of every link and
  requires one from the other side (``enable_mtls``), signed by ``ca.pem``. Host names are not
  checked (``verify_name_on_connect: false``): the CA is private and issues identities, not host
  names, and peers reach each other on whatever address gossip tells them;
- applies the access-control policy of :func:`phalanx.core.acl.zenoh_acl` (default deny; each
  identity may put, subscribe, query and declare only what the key table gives it) on every link,
  ingress and egress;
- logs the denials of what a peer sent, at most once per second per key, and counts them (``acl_denied``,
  ``acl_withheld`` and ``tls_refused`` in its status counters): :class:`DenialLog`.

How the denials are seen: Zenoh logs each access-control decision at TRACE level (target
``zenoh::net::routing::interceptor::access_control``, allowed and denied alike) and TLS handshake
refusals at WARN (``zenoh_link_tls``), to file descriptor 1. :func:`start_denial_log` sets that log
filter (unless ``RUST_LOG`` is set: Zenoh's own knob, e.g. ``RUST_LOG=error`` turns the denial log
off) and points fd 1 at an unlinked file that one thread tails (:func:`_capture_fd1`): denials are
parsed, counted and logged to stderr rate-limited; every other line goes on to the real stdout.
Python's own ``sys.stdout`` is re-pointed at the real stdout, so prints bypass the file.
"""

from __future__ import annotations

import io
import ipaddress
import json
import os
import re
import stat
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from phalanx.core import acl
from phalanx.core.errors import PhalanxError

IDENTITIES_FILE = "identities.json"
CA_FILE = "ca.pem"
ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
TLS_TARGET = "zenoh_link_tls"
LOG_FILTER = f"error,{TLS_TARGET}=warn,{ACL_TARGET}=trace"
TAIL_S = 0.1  # how often the log file is read
ROTATE_BYTES = 8 << 20  # the log file is replaced by a fresh one once this much of it was read
MAX_LOG_BYTES = 256 << 20  # dropped unread beyond this (a reader starved for long)


class SecureError(PhalanxError):
    """A ``--secure DIR`` that cannot be used (one line, exit 2)."""


# --------------------------------------------------------------------------------------------
# The directory


@dataclass(frozen=True)
class SecureDir:
    """A directory written by ``phalanx certs``."""

    path: Path
    identities: tuple[str, ...]
    scenario: str

    @property
    def ca(self) -> Path:
        return self.path / CA_FILE

    def cert(self, identity: str) -> Path:
        return self.path / f"{identity}.pem"

    def key(self, identity: str) -> Path:
        return self.path / f"{identity}.key"

    def check_identity(self, identity: str, what: str = "--secure") -> None:
        """The identity's certificate and key exist, and the key is readable by its owner only."""
        if identity not in self.identities:
            raise SecureError(
                f"{what} {self.path}: no identity '{identity}' in {IDENTITIES_FILE} "
                f"(identities: {', '.join(self.identities)}; `phalanx certs --scenario` makes them)"
            )
        for p in (self.cert(identity), self.key(identity)):
            if not p.is_file():
                raise SecureError(f"{what} {self.path}: {p.name} is missing (the certificate and key of '{identity}')")
        mode = self.key(identity).stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise SecureError(
                f"{what} {self.path}: {identity}.key is readable by others (mode {stat.S_IMODE(mode):o}; chmod 600 it)"
            )


def load_dir(path: str | Path, what: str = "--secure") -> SecureDir:
    """Read ``DIR/identities.json`` and check ``DIR/ca.pem``; errors are one line."""
    p = Path(path)
    if not p.is_dir():
        raise SecureError(f"{what} {p}: no such directory (make one with `phalanx certs {p}`)")
    if not (p / CA_FILE).is_file():
        raise SecureError(f"{what} {p}: no {CA_FILE} (make the certificates with `phalanx certs {p}`)")
    try:
        data = json.loads((p / IDENTITIES_FILE).read_text())
        names = tuple(str(n) for n in data["identities"])
        for n in names:
            acl.parse_identity(n)
    except FileNotFoundError:
        raise SecureError(f"{what} {p}: no {IDENTITIES_FILE} (make it with `phalanx certs {p}`)") from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SecureError(f"{what} {p}: {IDENTITIES_FILE} is not what `phalanx certs` writes ({err})") from None
    return SecureDir(p.resolve(), names, str(data.get("scenario", "")))


def identity_of(settings: Any) -> str:
    """The identity a process of these settings runs as (its certificate's common name)."""
    from phalanx.shell import settings as S

    if isinstance(settings, S.AgentSettings):
        return acl.identity("agent", settings.id)
    if isinstance(settings, S.LeaderSettings):
        return acl.identity("leader", settings.id)
    roles = (
        ("NetemSettings", "netem"),
        ("AdversarySettings", "adversary"),
        ("UpSettings", "up"),
        ("DashboardSettings", "dashboard"),
        ("RecorderSettings", "recorder"),
        ("ReplaySettings", "replay"),
        ("RouterSettings", "router"),
        ("FoxgloveSettings", "foxglove"),
    )
    for cls_name, role in roles:
        cls = getattr(S, cls_name, None)
        if cls is not None and isinstance(settings, cls):
            return acl.identity(role)
    raise SecureError(f"--secure: no process identity for {type(settings).__name__}")


# --------------------------------------------------------------------------------------------
# Zenoh configuration pieces


def check_endpoints(endpoints: list[str], what: str) -> None:
    for ep in endpoints:
        if not ep.startswith("tls/"):
            raise SecureError(f"{what} {ep}: with --secure every endpoint must be tls/<host>:<port>")


def endpoints_of(cfg_json: str) -> list[str]:
    """Endpoints of a config's ``listen/endpoints`` or ``connect/endpoints`` (a list, or a list per mode)."""
    try:
        v = json.loads(cfg_json)
    except (TypeError, ValueError):
        return []
    if isinstance(v, dict):
        return [str(e) for eps in v.values() if isinstance(eps, list) for e in eps]
    return [str(e) for e in v] if isinstance(v, list) else []


def zenoh_pieces(sd: SecureDir, identity: str) -> dict[str, Any]:
    """Zenoh 1.x config key -> value: mutual TLS with this identity's certificate, TLS links only,
    and the access-control policy of every identity in the directory."""
    sd.check_identity(identity)
    cert, key = str(sd.cert(identity)), str(sd.key(identity))
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": str(sd.ca),
        "transport/link/tls/listen_certificate": cert,
        "transport/link/tls/listen_private_key": key,
        "transport/link/tls/connect_certificate": cert,
        "transport/link/tls/connect_private_key": key,
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/verify_name_on_connect": False,
        "transport/link/tls/close_link_on_expiration": True,
        "access_control": acl.zenoh_acl(sd.identities),
    }


# --------------------------------------------------------------------------------------------
# The dashboard's HTTP


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def http_refusal(host: str, *, https: bool, insecure_http: bool) -> str | None:
    """Why a ``--secure`` dashboard must not serve plain HTTP on ``host``, or None."""
    if https or insecure_http or is_loopback(host):
        return None
    return (
        f"--secure: the dashboard on --host {host} (not loopback) would take the bearer token over plain HTTP: "
        f"give --https (the dashboard certificate of --secure DIR), --tls-cert/--tls-key, or --insecure-http"
    )


def https_files(*, https: bool, cert: Path | None, key: Path | None, secure: Path | None) -> tuple[Path, Path] | None:
    """The dashboard's HTTPS certificate and key: ``--tls-cert/--tls-key``, or with ``--https`` the
    dashboard identity of ``--secure DIR``; None for plain HTTP."""
    if (cert is None) != (key is None):
        raise SecureError("--tls-cert and --tls-key go together")
    if cert is not None and key is not None:
        for flag, f in (("--tls-cert", cert), ("--tls-key", key)):
            if not Path(f).is_file():
                raise SecureError(f"{flag} {f}: no such file")
        return Path(cert), Path(key)
    if not https:
        return None
    if secure is None:
        raise SecureError("--https: needs --secure DIR (its dashboard certificate) or --tls-cert/--tls-key")
    sd = load_dir(secure)
    name = acl.identity("dashboard")
    sd.check_identity(name)
    return sd.cert(name), sd.key(name)


# --------------------------------------------------------------------------------------------
# Denials


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LINE = re.compile(
    r"^\S+\s+(?P<level>TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:\S+\s+)?ThreadId\((?P<thread>\d+)\)\s+"
    r"(?P<target>[\w:]+):\s(?P<msg>.*)$"
)
_CACHING = re.compile(r"^ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>.*)` \.\.\.$")
_DECISION = re.compile(
    r"^(?P<cached>Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? "
    r"is (?P<verdict>authorized|unauthorized) to (?P<what>.+?) \((?P<flow>ingress|egress)\) "
    r"on (?P<key>.*)$"
)
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_LAST_CACHED = "Declare Liveliness Subscriber"  # the last of the nine decisions a cache computation logs
# the lines worth parsing: every other access-control line is an allowed message (most of them)
_MARKERS = (
    b"unauthorized",
    b"caching permissions",
    b"Liveliness Subscriber",
    b"did not match",
    b"Hint: increase",
    b"Skipping name verification",
)
_TLS_ACCEPT_ERROR = "Hint: increase the system open file limit."  # zenoh-link-tls appends it to every accept error
_NO_SUBJECT = re.compile(r"^(?P<zid>[0-9a-f]+) did not match any configured ACL subject")


@dataclass(frozen=True)
class Denial:
    """One access-control denial that Zenoh logged."""

    what: str  # "Put", "Declare Subscriber", "Query", ...
    flow: str  # ingress: from the remote; egress: to it
    key: str
    remote: str  # its certificate's common name, or its Zenoh id when unknown


class DenialParser:
    """Zenoh's log lines -> denials. Pure state machine, fed line by line.

    Zenoh computes a key's permissions for every message type once per declared key expression,
    logging each ("caching permissions for `K`", then one decision line per type); those lines are
    not denials of a message and are skipped. Decisions on cached keys name the remote by its Zenoh
    id only: the common name is remembered from its earlier lines.
    """

    def __init__(self) -> None:
        self.caching: dict[str, tuple[str, str]] = {}  # thread -> (flow, key) of a cache computation
        self.names: dict[str, str] = {}  # zid -> common name
        self.unmatched: list[str] = []  # zids whose certificate matched no identity (info lines)

    def feed(self, line: str) -> Denial | str | bool | None:
        """A :class:`Denial`, a refused TLS connection (its reason), True for a line to swallow
        (Zenoh's note that host names are not verified, which ``--secure`` chose), or None."""
        m = _LINE.match(_ANSI.sub("", line).rstrip("\r\n"))
        if m is None:
            return None
        target, msg, thread = m["target"], m["msg"], m["thread"]
        if target.startswith(TLS_TARGET):
            if _TLS_ACCEPT_ERROR in msg:  # the accept loop's error: a failed handshake
                return msg.split(". " + _TLS_ACCEPT_ERROR)[0].strip()
            return True if "Skipping name verification" in msg else None
        if not target.startswith(ACL_TARGET):
            return None
        c = _CACHING.match(msg)
        if c is not None:
            self.caching[thread] = (c["flow"], c["key"])
            return None
        ns = _NO_SUBJECT.match(msg)
        if ns is not None:
            self.unmatched.append(ns["zid"])
            return None
        d = _DECISION.match(msg)
        if d is None:
            return None
        if d["subject"]:
            cn = _CN.search(d["subject"])
            if cn is not None:
                self.names[d["zid"]] = cn.group(1)
        in_cache = self.caching.get(thread)
        if in_cache is not None and not d["cached"] and in_cache == (d["flow"], d["key"]):
            if d["what"] == _LAST_CACHED:
                self.caching.pop(thread, None)
            return None  # a line of the cache computation
        self.caching.pop(thread, None)
        if d["verdict"] != "unauthorized":
            return None
        return Denial(d["what"], d["flow"], d["key"], self.names.get(d["zid"], d["zid"]))


class DenialLog:
    """Counts denials and logs them to stderr, at most once per ``interval_s`` per key.

    Ingress denials (something a peer *sent* that its identity may not send: never in a healthy
    swarm) count as ``acl_denied`` and are logged at most once per second per key. Egress denials
    (Zenoh withholding a message from a peer not entitled to it) count as ``acl_withheld`` and are
    not logged: every healthy swarm has them, since peers announce each subscription to every peer
    and the policy withholds the announcements a peer has no use for. Refused TLS handshakes count
    as ``tls_refused`` and are logged at most once per second per reason.
    """

    COUNTERS = ("acl_denied", "acl_withheld", "tls_refused")

    def __init__(self, who: str, interval_s: float = 1.0, out: Any = None):
        self.who = who
        self.interval_s = interval_s
        self.out = out
        self.parser = DenialParser()
        self.counts: defaultdict[str, int] = defaultdict(int)
        self._sinks: list[Any] = []
        self._last: dict[str, float] = {}
        self._more: defaultdict[str, int] = defaultdict(int)
        self._told_unmatched: set[str] = set()

    def count_into(self, counters: Any) -> None:
        """Also count into ``counters`` (a process's status counters; the keys exist from now on, so
        a reader copying the dict never sees it change size)."""
        for k in self.COUNTERS:
            counters[k] = counters.get(k, 0) + self.counts.get(k, 0)
        self._sinks.append(counters)

    def _bump(self, name: str) -> None:
        self.counts[name] += 1
        for s in self._sinks:
            s[name] = s.get(name, 0) + 1

    def _say(self, key: str, text: str) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._more[key] += 1
            return
        self._last[key] = now
        more = self._more.pop(key, 0)
        tail = f" (+{more} more since last report)" if more else ""
        out = self.out if self.out is not None else sys.stderr
        print(f"[{self.who}] {text}{tail}", file=out, flush=True)

    def line(self, line: str) -> bool:
        """Handle one Zenoh log line; True if it was a denial (consumed)."""
        got = self.parser.feed(line)
        while self.parser.unmatched:
            zid = self.parser.unmatched.pop()
            if zid not in self._told_unmatched:
                self._told_unmatched.add(zid)
                self._say(
                    f"unmatched/{zid}",
                    f"access control: Zenoh peer {zid} presents a certificate of no "
                    f"identity of the swarm: everything it sends is denied",
                )
        if got is None:
            return False
        if got is True:
            return True
        if isinstance(got, str):
            self._bump("tls_refused")
            self._say(f"tls/{got}", f"TLS: refused a connection: {got}")
            return True
        assert isinstance(got, Denial)
        if got.flow == "ingress":
            self._bump("acl_denied")
            self._say(got.key, f"access control: denied {got.what} on {got.key} from {got.remote}")
        else:
            self._bump("acl_withheld")
        return True


_LOG: DenialLog | None = None
_LOCK = threading.Lock()


def denial_log() -> DenialLog | None:
    """This process's denial log, once :func:`start_denial_log` ran."""
    return _LOG


def start_denial_log(who: str) -> DenialLog:
    """Once per process, before the first ``zenoh.init_log*`` call: Zenoh's log filter for denials
    and the fd-1 pipe that :class:`DenialLog` reads (see the module docstring)."""
    global _LOG
    with _LOCK:
        if _LOG is not None:
            return _LOG
        import zenoh

        log = DenialLog(who)
        real = _capture_fd1(log)
        zenoh.init_log_from_env_or(LOG_FILTER)
        _LOG = log
        if real is not None:
            sys.stdout.flush()
            sys.stdout = io.TextIOWrapper(
                os.fdopen(real, "wb"), encoding="utf-8", errors="replace", line_buffering=True
            )
        return log


def _capture_fd1(log: DenialLog) -> int | None:
    """Point fd 1 at an unlinked file that a daemon thread tails; returns a descriptor of the real stdout.

    A file, not a pipe: Zenoh writes its trace from its own threads (and from calls made with the
    interpreter lock held), so a full pipe whose reader waits for the interpreter would stall the
    session, or deadlock it. Appends to a file never wait; the reader takes what was written every
    :data:`TAIL_S`.

    The file is never truncated under a writer: a line appended between the reader's last read and
    a truncation would be lost, and losing the "caching permissions" line of a cache computation
    turns its decisions into false denials. Instead, once :data:`ROTATE_BYTES` are read, fd 1 is
    pointed at a fresh file (``dup2`` is atomic: a write in progress finishes in the old file), the
    old file is read to its end one :data:`TAIL_S` later and only then closed. A reader that falls
    :data:`MAX_LOG_BYTES` behind (starved for long) rotates and drops the unread rest: the counts
    are then a lower bound.
    """
    try:
        sys.stdout.flush()
        real = os.dup(1)
        fd = _unlinked_log_file()
    except (OSError, ValueError):
        return None
    os.dup2(fd, 1)

    def handle(lines: list[bytes]) -> None:
        keep = []
        for raw in lines:
            if b"access_control" in raw or b"zenoh_link_tls" in raw:
                if any(m in raw for m in _MARKERS):
                    try:
                        if log.line(raw.decode("utf-8", "replace")):
                            continue
                    except Exception:  # noqa: BLE001 - a log line must never kill the reader
                        pass
                if b"TRACE" in raw or b"DEBUG" in raw:
                    continue  # the access-control trace of an allowed message
            keep.append(raw)
        if keep:
            try:
                os.write(real, b"\n".join(keep) + b"\n")
            except OSError:
                pass

    def tail() -> None:
        reader = _LogReader(fd, handle)
        while True:
            time.sleep(TAIL_S)
            try:
                reader.read()
                if reader.offset >= ROTATE_BYTES or reader.behind() > MAX_LOG_BYTES:
                    fresh = _unlinked_log_file()
                    os.dup2(fresh, 1)  # from here on Zenoh appends to the fresh file
                    time.sleep(TAIL_S)  # writes already under way land in the old one
                    if reader.behind() <= MAX_LOG_BYTES:
                        reader.read()
                    reader = reader.follow(fresh)
            except OSError:
                return

    threading.Thread(target=tail, name="zenoh-log", daemon=True).start()
    return real


def _unlinked_log_file() -> int:
    base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()
    path = os.path.join(base, f"phalanx-zenoh-log-{os.getpid()}-{threading.get_ident()}-{time.monotonic_ns()}")
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o600)
    os.unlink(path)
    return fd


class _LogReader:
    """Reads one log file's complete lines from where it left off; a partial last line is kept for
    the next read (or the next file: a line is never split, but a rotation must not drop it)."""

    def __init__(self, fd: int, handle: Any, carry: bytes = b""):
        self.fd, self.handle, self.buf, self.offset = fd, handle, carry, 0

    def behind(self) -> int:
        return os.fstat(self.fd).st_size - self.offset

    def read(self) -> None:
        size = os.fstat(self.fd).st_size
        while self.offset < size:
            chunk = os.pread(self.fd, min(1 << 20, size - self.offset), self.offset)
            if not chunk:
                break
            self.offset += len(chunk)
            self.buf += chunk
            *lines, self.buf = self.buf.split(b"\n")
            self.handle(lines)

    def follow(self, fd: int) -> _LogReader:
        os.close(self.fd)
        return _LogReader(fd, self.handle, self.buf)
