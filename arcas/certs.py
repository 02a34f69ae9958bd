"""``arcas certs init DIR``: a site's certificate authority and the certificates signed by it.

``ca.pem`` (give it to headsets: the reference client's ``--ca``) and ``ca.key`` (keep it offline);
``gateway.pem``/``gateway.key``, the headset gateway's TLS server certificate, ``router.pem``/``.key``,
the Zenoh router's, and ``viewer.pem``/``.key`` for the views' wss:// (the foxglove service), all valid
for the names and addresses given with ``--host`` (plus localhost);
and one client certificate per service and for
``operator`` (common name = who it is), for mutual TLS on the bus. ECDSA P-256 keys, made with the
``cryptography`` package; nothing here is home-made crypto.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import ipaddress
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services import SERVICE_NAMES

VALID_DAYS = 825  # the longest a server certificate is trusted by common clients


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ARCAS site"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    os.chmod(path, 0o600)


def _sign(
    subject: str,
    public_key: ec.EllipticCurvePublicKey,
    issuer: x509.Name,
    issuer_key: ec.EllipticCurvePrivateKey,
    *,
    ca: bool = False,
    hosts: Sequence[str] = (),
    server: bool = False,
) -> x509.Certificate:
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(subject))
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
    )
    if ca:
        builder = builder.add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
        )
    else:
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = builder.add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
    if hosts:
        names: list[x509.GeneralName] = []
        for host in hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return builder.sign(issuer_key, hashes.SHA256())


def init(directory: Path, hosts: Sequence[str]) -> dict[str, Path]:
    """Make the CA and every certificate in ``directory``; returns the files by name."""
    directory.mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _sign("ARCAS site CA", ca_key.public_key(), _name("ARCAS site CA"), ca_key, ca=True)
    _write_key(directory / "ca.key", ca_key)
    (directory / "ca.pem").write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    files = {"ca": directory / "ca.pem"}
    # Servers: the headset gateway, the router and the viewers' wss:// (foxglove); then the bus clients.
    who = [
        ("gateway", True),
        ("router", True),
        ("viewer", True),
        *((name, False) for name in (*SERVICE_NAMES, "operator")),
    ]
    for name, server in who:
        key = ec.generate_private_key(ec.SECP256R1())
        names = [*hosts, "localhost", "127.0.0.1"] if server else []
        cert = _sign(name, key.public_key(), ca_cert.subject, ca_key, hosts=names, server=server)
        _write_key(directory / f"{name}.key", key)
        (directory / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        files[name] = directory / f"{name}.pem"
    return files


def fingerprint(pem: bytes) -> str:
    """SHA-256 of a certificate's DER bytes, hex: what the reference client's ``--pin`` takes."""
    der = x509.load_pem_x509_certificate(pem).public_bytes(serialization.Encoding.DER)
    return hashlib.sha256(der).hexdigest()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas certs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("init", help="make a site CA and the certificates it signs")
    make.add_argument("directory", type=Path)
    make.add_argument(
        "--host",
        action="append",
        default=[],
        help="a name or address headsets reach the gateway by (repeatable; localhost is always in)",
    )
    args = parser.parse_args(argv)
    if (args.directory / "ca.key").exists():
        sys.stderr.write(f"arcas certs: {args.directory} already has a CA; use another directory\n")
        return 1
    files = init(args.directory, args.host)
    print(f"site CA and {len(files) - 1} certificates in {args.directory}")
    print(f"gateway certificate SHA-256 (for --pin): {fingerprint(files['gateway'].read_bytes())}")
    return 0
