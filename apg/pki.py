"""``apg pki``: a certificate authority, the RSU's and each vehicle's certificate, and the
Zenoh access rules that bind each vehicle's certificate to its own keys.

For a deployment's first steps and for tests; a real deployment's CA lives offline (or
in its PKI of choice) and issues the same files.  ``apg pki --out DIR --rsu-id rsu1
--vehicles cav-1,cav-2`` writes ``ca.pem``/``ca.key``, ``rsu.pem``/``rsu.key``,
``<id>.pem``/``<id>.key`` per vehicle (its common name is its vehicle id, which the
access rules go by), ``<name>.pem``/``<name>.key`` per ``--gateway name=id,id`` (one
certificate allowed to speak for each vehicle listed: a virtual fleet, a radio gateway)
and ``access.json`` (the RSU's ``--zenoh-access-file``); and the Ed25519 signing keys
as JWKs: ``rsu.jwk`` (the RSU's ``--signing-key``) and ``rsu.pub.jwk`` (the vehicles'
``--rsu-key``), ``<name>.jwk`` per vehicle and gateway (their ``--signing-key``) and
``state-keys.jwks`` (the RSU's ``--signing-state-keys``).  Keys are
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
             ca_name: str = "apg-rsu-ca", gateways: dict[str, list[str]] | None = None,
             ) -> dict[str, Any]:  # fmt: skip
    """Write the CA, the RSU's, the vehicles' and the gateways' certificates and the
    access rules into ``out``; a summary of what was written.  A gateway's certificate
    (common name: its name) may speak for each vehicle it lists, and only those."""
    from service.bus.zenoh import access_control
    from service.keys import check_id
    from service.signing import new_key, public_jwk

    gateways = gateways or {}
    for vid in [*vehicles, *(v for vs in gateways.values() for v in vs)]:
        check_id(vid, "vehicle_id")
    if not vehicles and not gateways:
        raise ValueError("give --vehicles or --gateway: no one could use the RSU")
    access = access_control(rsu_id, vehicles, gateways)  # checks names before writing
    if "rsu" in {*vehicles, *gateways}:
        raise ValueError("'rsu' names the RSU's own certificate: pick another name")
    out.mkdir(parents=True, exist_ok=True)
    ca_key = _key()
    ca = _certificate(ca_name, ca_key, None, ca_key, days, ca=True)
    _write(out, "ca", ca_key, ca)
    for name in ("rsu", *vehicles, *gateways):
        key = _key()
        _write(out, name, key, _certificate(name, key, ca, ca_key, days, ca=False))
    (out / "access.json").write_text(json.dumps(access, indent=2))
    # Ed25519 signing keys (service/signing.py): the RSU's, and each vehicle's and
    # gateway's, with the public set the RSU checks states against
    public = []
    for name in ("rsu", *vehicles, *gateways):
        jwk = new_key(rsu_id if name == "rsu" else name)
        _write_secret(out / f"{name}.jwk", json.dumps(jwk, indent=2))
        if name == "rsu":
            (out / "rsu.pub.jwk").write_text(json.dumps(public_jwk(jwk), indent=2))
        else:
            public.append({**public_jwk(jwk), "vehicles": gateways.get(name, [name])})
    (out / "state-keys.jwks").write_text(json.dumps({"keys": public}, indent=2))
    return {"out": str(out), "ca": "ca.pem", "rsu": "rsu.pem", "vehicles": vehicles,
            "gateways": gateways, "access": "access.json", "rsu_signing_key": "rsu.jwk",
            "rsu_public_key": "rsu.pub.jwk", "state_keys": "state-keys.jwks"}  # fmt: skip


def _write_secret(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(0o600)


def add_parser(sub: Any) -> None:
    pki = sub.add_parser(
        "pki",
        help="make a CA, the RSU's and vehicles' certificates and the Zenoh access rules",
        description=(
            "Writes ca.pem, rsu.pem, <vehicle>.pem (each with its .key) and access.json into "
            "--out: mutual TLS for tls/ endpoints (--zenoh-tls-*) and access rules that let "
            "each vehicle's certificate put only its own state and hear only its own "
            "advisories (--zenoh-access-file); and Ed25519 signing keys as JWKs: rsu.jwk "
            "(--signing-key), rsu.pub.jwk (the vehicles' --rsu-key), <vehicle>.jwk and "
            "state-keys.jwks (--signing-state-keys)."
        ),
    )
    pki.add_argument("--out", required=True, type=Path)
    pki.add_argument("--rsu-id", required=True)
    pki.add_argument("--vehicles", default="", help="comma-separated vehicle ids")
    pki.add_argument(
        "--gateway",
        action="append",
        default=[],
        metavar="NAME=ID,ID,...",
        help="a certificate NAME that speaks for the vehicles listed (a virtual fleet, a "
        "radio gateway); repeat for several",
    )
    pki.add_argument("--days", type=int, default=365)
    pki.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    vehicles = [v.strip() for v in args.vehicles.split(",") if v.strip()]
    gateways: dict[str, list[str]] = {}
    for item in args.gateway:
        name, sep, ids = item.partition("=")
        if not sep or not name.strip():
            print(f"apg pki: --gateway {item!r}: expected NAME=ID,ID,...", file=sys.stderr)
            return 2
        gateways.setdefault(name.strip(), []).extend(v.strip() for v in ids.split(",") if v.strip())
    try:
        doc = make_pki(args.out, args.rsu_id, vehicles, days=args.days, gateways=gateways)
    except ValueError as exc:
        print(f"apg pki: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=2))
    return 0
