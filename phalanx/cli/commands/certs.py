"""``phalanx certs DIR [--scenario S] [--days N] [--host NAME ...] [--force]``: a local CA and one key
pair per process identity of the scenario, for ``--secure DIR``.

Writes ``DIR/ca.pem`` (a self-signed CA, ECDSA P-256), ``DIR/<identity>.pem`` and
``DIR/<identity>.key`` for every identity of :func:`phalanx.core.acl.identities` (``agent-<i>`` per
follower, ``leader-<k>`` per leader, ``netem``, ``adversary``, ``dashboard``, ``recorder``, ``up``,
``replay``, ``client`` for tools, ``router``), the identity in the certificate's common name, and
``DIR/identities.json`` (the list the access-control policy is generated from). Valid for ``--days``
(7 by default). The CA's private key is not kept: nobody holding ``DIR`` can mint a new identity;
to add one, make the whole set again (``--force``). Files are 0600, the directory 0700.

The dashboard's certificate also names ``localhost``, 127.0.0.1, ::1 and every ``--host`` (for
HTTPS). An existing set is never overwritten without ``--force`` (one line, exit 2, nothing
changed); with it, the files are replaced one by one through a rename, and the pairs of identities
the new set no longer has are removed.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
from pathlib import Path

from phalanx.core import acl
from phalanx.core.errors import PhalanxError

DEFAULT_DAYS = 7
MAX_DAYS = 3650


class CertsError(PhalanxError):
    """A ``phalanx certs`` call that cannot go ahead (one line, exit 2)."""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="where to write ca.pem, <identity>.pem/.key and identities.json")
    p.add_argument(
        "--scenario",
        default="paper-case1",
        metavar="S",
        help="preset or scenario file whose followers and leaders get identities (default: paper-case1)",
    )
    p.add_argument(
        "--days",
        type=int,
        default=DEFAULT_DAYS,
        metavar="N",
        help=f"validity of every certificate, days (default: {DEFAULT_DAYS})",
    )
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="a DNS name or IP address the dashboard is reached at over HTTPS (repeatable)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing set")


def _files(names: list[str]) -> list[str]:
    return ["ca.pem", "identities.json", *(f"{n}{ext}" for n in names for ext in (".pem", ".key"))]


def _write(path: Path, data: bytes) -> None:
    """Write owner-only through a temporary file and a rename (a reader never sees half a key)."""
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _san(hosts: list[str]) -> list[object]:
    from cryptography import x509

    out: list[object] = []
    for h in dict.fromkeys(hosts):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def make(directory: Path, names: list[str], *, scenario: str, days: int, hosts: list[str]) -> dict[str, bytes]:
    """The files of a new set: name -> bytes (nothing written)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = dt.datetime.now(dt.UTC).replace(microsecond=0)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Phalanx"),
                x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, scenario[:64] or "swarm"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    def usage(*, ca: bool) -> x509.KeyUsage:
        return x509.KeyUsage(
            digital_signature=True,
            content_commitment=False,
            key_encipherment=False,
            data_encipherment=False,
            key_agreement=False,
            key_cert_sign=ca,
            crl_sign=ca,
            encipher_only=False,
            decipher_only=False,
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(f"Phalanx CA ({scenario})"[:64])
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    out = {"ca.pem": ca_cert.public_bytes(pem)}
    eku = x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH])
    aki = x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key())
    for n in names:
        key = ec.generate_private_key(ec.SECP256R1())
        alt = [n, *(["localhost", "127.0.0.1", "::1", *hosts] if n == "dashboard" else [])]
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(n))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(usage(ca=False), critical=True)
            .add_extension(eku, critical=False)
            .add_extension(x509.SubjectAlternativeName(_san(alt)), critical=False)  # type: ignore[arg-type]
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(aki, critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        out[f"{n}.pem"] = cert.public_bytes(pem)
        out[f"{n}.key"] = key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    meta = {
        "scenario": scenario,
        "identities": names,
        "not_before": start.isoformat(),
        "not_after": end.isoformat(),
        "ca_sha256": ca_cert.fingerprint(hashes.SHA256()).hex(),
    }
    out["identities.json"] = (json.dumps(meta, indent=1) + "\n").encode()
    return out


def run(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import load_scenario

    directory = Path(args.dir)
    if not (1 <= args.days <= MAX_DAYS):
        raise CertsError(f"--days {args.days}: must be between 1 and {MAX_DAYS}")
    sc = load_scenario(args.scenario)
    names = acl.identities(sc.follower_ids, sc.leader_ids)
    if directory.exists() and not directory.is_dir():
        raise CertsError(f"{directory}: exists and is not a directory")
    old: list[str] = []
    if directory.is_dir():
        present = [f for f in _files(names) if (directory / f).exists()]
        try:
            old = [str(n) for n in json.loads((directory / "identities.json").read_text())["identities"]]
        except (OSError, ValueError, KeyError, TypeError):
            old = []
        present += [f for f in _files(old) if (directory / f).exists() and f not in present]
        if present and not args.force:
            raise CertsError(
                f"{directory}: holds a certificate set already ({present[0]}, {len(present)} files); "
                f"--force replaces it"
            )
    files = make(directory, names, scenario=sc.name, days=args.days, hosts=list(args.host))
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    for fname in ["ca.pem", *(f for f in files if f not in ("ca.pem", "identities.json")), "identities.json"]:
        _write(directory / fname, files[fname])
    stale = [f for f in _files(old) if f not in files and (directory / f).exists()]
    for f in stale:
        (directory / f).unlink()
    gone = f"; removed {len(stale)} files of identities no longer in the set" if stale else ""
    print(
        f"certs: {directory}: CA and {len(names)} identities of {sc.name} ({', '.join(names)}), "
        f"valid {args.days} days{gone}"
    )
    return 0
