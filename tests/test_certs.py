"""``phalanx certs`` and the one-line errors of ``--secure``; the dashboard's HTTP under ``--secure``.

The certificates are checked with the ``cryptography`` package itself: every leaf is signed by the
CA, names its identity, is valid for ``--days``, serves both TLS sides, and its key matches.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import re
import ssl
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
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


def _snapshot(d: Path) -> dict[str, tuple[str, int, int]]:
    return {
        p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns, stat.S_IMODE(p.stat().st_mode))
        for p in sorted(d.iterdir())
    }


def _one_error_line(p: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert len(lines) == 1 and lines[0].startswith("phalanx: error: ") and "Traceback" not in p.stderr, p.stderr
    return lines[0]


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("c") / "certs"
    p = _phalanx(
        "certs", str(d), "--scenario", "paper-case2", "--days", "3", "--host", "10.1.2.3", "--host", "swarm.lab"
    )
    assert p.returncode == 0, p.stderr
    return d


def test_certs_make_a_ca_and_one_pair_per_identity(certs: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    assert stat.S_IMODE(certs.stat().st_mode) == 0o700
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in certs.iterdir())
    names = json.loads((certs / "identities.json").read_text())["identities"]
    assert names == [
        *(f"agent-{i}" for i in range(1, 7)),
        "leader-7",
        "leader-8",
        "leader-9",
        "netem",
        "adversary",
        "dashboard",
        "recorder",
        "up",
        "replay",
        "foxglove",
        "client",
        "router",
    ]
    assert sorted(p.name for p in certs.iterdir()) == sorted(
        ["ca.pem", "identities.json", *(f"{n}.{e}" for n in names for e in ("pem", "key"))]
    )
    assert not list(certs.glob("ca.key"))  # the CA's key is not kept: nobody can mint an identity
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for n in names:
        cert = x509.load_pem_x509_certificate((certs / f"{n}.pem").read_bytes())
        key = serialization.load_pem_private_key((certs / f"{n}.key").read_bytes(), password=None)
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == n
        assert key.public_key().public_numbers() == cert.public_key().public_numbers()
        life = cert.not_valid_after_utc - cert.not_valid_before_utc
        assert dt.timedelta(days=3) <= life <= dt.timedelta(days=3, minutes=6)
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    san = (
        x509.load_pem_x509_certificate((certs / "dashboard.pem").read_bytes())
        .extensions.get_extension_for_class(x509.SubjectAlternativeName)
        .value
    )
    assert {"dashboard", "localhost", "swarm.lab"} <= set(san.get_values_for_type(x509.DNSName))
    assert {"127.0.0.1", "10.1.2.3"} <= {str(a) for a in san.get_values_for_type(x509.IPAddress)}


def test_certs_refuse_an_existing_set_without_force(certs: Path, tmp_path: Path) -> None:
    before = _snapshot(certs)
    line = _one_error_line(_phalanx("certs", str(certs)))
    assert str(certs) in line and "--force" in line
    assert _snapshot(certs) == before  # nothing changed
    # --force: a new set (new CA), and the identities the new scenario lacks are gone
    copy = tmp_path / "copy"
    copy.mkdir(mode=0o700)
    for p in certs.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
        os.chmod(copy / p.name, 0o600)
    p = _phalanx("certs", str(copy), "--force", "--scenario", "paper-case1")
    assert p.returncode == 0, p.stderr
    assert "removed 6 files" in p.stdout
    assert not (copy / "leader-9.key").exists() and (copy / "leader-0.key").exists()
    assert (copy / "ca.pem").read_bytes() != (certs / "ca.pem").read_bytes()
    assert _one_error_line(_phalanx("certs", str(tmp_path / "x"), "--days", "0")).endswith("between 1 and 3650")


def test_secure_errors_are_one_line(certs: Path, tmp_path: Path) -> None:
    line = _one_error_line(_phalanx("netem", "paper-case2", "--secure", str(tmp_path / "nope")))
    assert "--secure" in line and "PHALANX_SECURE" in line and "phalanx certs" in line
    line = _one_error_line(_phalanx("netem", "paper-case2", "--secure", str(certs), "--connect", "tcp/127.0.0.1:7447"))
    assert line.endswith("--connect tcp/127.0.0.1:7447: with --secure every endpoint must be tls/<host>:<port>")
    bad = tmp_path / "bad"
    bad.mkdir(mode=0o700)
    for p in certs.iterdir():
        if p.name != "netem.key":
            (bad / p.name).write_bytes(p.read_bytes())
            os.chmod(bad / p.name, 0o600)
    assert "netem.key is missing" in _one_error_line(_phalanx("netem", "paper-case2", "--secure", str(bad)))
    (bad / "netem.key").write_bytes((certs / "netem.key").read_bytes())
    os.chmod(bad / "netem.key", 0o644)
    assert "netem.key is readable by others" in _one_error_line(_phalanx("netem", "paper-case2", "--secure", str(bad)))
    line = _one_error_line(_phalanx("leader", "paper-case1", "--id", "0", "--secure", str(certs)))
    assert "no identity 'leader-0'" in line  # the set was made for paper-case2 (leaders 7, 8, 9)


def test_dashboard_refuses_plain_http_off_loopback_under_secure(certs: Path) -> None:
    line = _one_error_line(
        _phalanx("dashboard", "paper-case2", "--secure", str(certs), "--host", "0.0.0.0", "--port", "0")
    )
    assert "plain HTTP" in line and "--https" in line and "--insecure-http" in line


def test_dashboard_serves_https_from_the_swarm_ca(certs: Path) -> None:
    env = dict(ENV, PHALANX_TOKEN="https-test")
    argv = [
        sys.executable,
        "-m",
        "phalanx",
        "dashboard",
        "paper-case2",
        "--secure",
        str(certs),
        "--https",
        "--port",
        "0",
    ]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        url = None
        end = time.monotonic() + 120
        while url is None and time.monotonic() < end:
            line = p.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            m = re.match(r"dashboard: (https://127\.0\.0\.1:\d+)/", line)
            url = m.group(1) if m else None
        assert url, p.stderr.read() if p.poll() is not None else "no dashboard line"  # type: ignore[union-attr]
        ctx = ssl.create_default_context(cafile=str(certs / "ca.pem"))
        r = httpx.get(url + "/api/health", verify=ctx, timeout=10)
        assert r.status_code == 200 and r.json()["secure"] is True
        assert httpx.post(url + "/api/attacks", json={}, verify=ctx, timeout=10).status_code == 401
        with pytest.raises(httpx.HTTPError):  # a client that does not trust the swarm's CA
            httpx.get(url + "/api/health", timeout=5)
        with pytest.raises(httpx.HTTPError):  # plain HTTP on the same port
            httpx.get(url.replace("https://", "http://") + "/api/health", timeout=5)
    finally:
        p.terminate()
        p.wait(20)
