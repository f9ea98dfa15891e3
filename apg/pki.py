"""``apg pki``: a certificate authority, the RSU's and each vehicle's certificate, and the
Zenoh access rules that bind each vehicle's certificate to its own keys.

For a deployment's first steps and for tests; a real deployment's CA lives offline (or
in its PKI of choice) and issues the same files.  ``apg pki --out DIR --rsu-id rsu1
--vehicles cav-1,cav-2`` writes ``ca.pem``/``ca.key``, ``rsu.pem``/``rsu.key``,
``<id>.pem``/``<id>.key`` per vehicle (its common name is its vehicle id, which the
access rules go by) and ``access.json`` (the RSU's ``--zenoh-access-file``).  Keys are
ECDSA P-256, certificates valid for ``--days``.  ``cryptography`` does the X.509 work.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "make_pki"]


def _key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write(out: Path, name: str, key: Any, cert: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())  # fmt: skip
    (out / f"{name}.key").write_bytes(pem)
    (out / f"{name}.key").chmod(0o600)
    (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _certificate(name: str, key: Any, issuer: Any, issuer_key: Any, days: int, ca: bool) -> Any:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject if issuer is None else issuer.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if not ca:
        san = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = builder.add_extension(x509.SubjectAlternativeName(san), critical=False)
        builder = builder.add_extension(x509.ExtendedKeyUsage(usage), critical=False)
    return builder.sign(issuer_key, hashes.SHA256())


def make_pki(out: Path, rsu_id: str, vehicles: list[str], *, days: int = 365,
             ca_name: str = "apg-rsu-ca") -> dict[str, Any]:  # fmt: skip
    """Write the CA, the RSU's and the vehicles' certificates and the access rules into
    ``out``; a summary of what was written."""
    from service.bus.zenoh import access_control
    from service.keys import check_id

    for vid in vehicles:
        check_id(vid, "vehicle_id")
    out.mkdir(parents=True, exist_ok=True)
    ca_key = _key()
    ca = _certificate(ca_name, ca_key, None, ca_key, days, ca=True)
    _write(out, "ca", ca_key, ca)
    for name in ("rsu", *vehicles):
        key = _key()
        _write(out, name, key, _certificate(name, key, ca, ca_key, days, ca=False))
    (out / "access.json").write_text(json.dumps(access_control(rsu_id, vehicles), indent=2))
    return {"out": str(out), "ca": "ca.pem", "rsu": "rsu.pem", "vehicles": vehicles,
            "access": "access.json"}  # fmt: skip


def add_parser(sub: Any) -> None:
    pki = sub.add_parser(
        "pki",
        help="make a CA, the RSU's and vehicles' certificates and the Zenoh access rules",
        description=(
            "Writes ca.pem, rsu.pem, <vehicle>.pem (each with its .key) and access.json into "
            "--out: mutual TLS for tls/ endpoints (--zenoh-tls-*) and access rules that let "
            "each vehicle's certificate put only its own state and hear only its own "
            "advisories (--zenoh-access-file)."
        ),
    )
    pki.add_argument("--out", required=True, type=Path)
    pki.add_argument("--rsu-id", required=True)
    pki.add_argument("--vehicles", required=True, help="comma-separated vehicle ids")
    pki.add_argument("--days", type=int, default=365)
    pki.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    vehicles = [v.strip() for v in args.vehicles.split(",") if v.strip()]
    try:
        doc = make_pki(args.out, args.rsu_id, vehicles, days=args.days)
    except ValueError as exc:
        print(f"apg pki: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=2))
    return 0
