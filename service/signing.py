"""Ed25519 signatures on the wire: JWS compact serialization (RFC 7515) with ``EdDSA``
(RFC 8037), keys as JWK.

A signed message is the JWS of the message's own JSON bytes:
``BASE64URL({"alg":"EdDSA","kid":KID}) . BASE64URL(payload) . BASE64URL(signature)``,
the signature over the first two parts joined by the dot.  Every language has a JWS
library that reads it, and nothing has to re-serialize the JSON to check it: the
signed bytes travel as they are.  A plain message starts with ``{``, a signed one with
``eyJ`` (the encoding of ``{"``), so a receiver tells them apart without being told.

Who signs what (docs/security.md, "Signatures"):

* the RSU signs every advisory and plan it sends, on every transport, with its key
  (``--signing-key``, a private JWK); a vehicle that holds the RSU's public key
  (``apg fleet|obu --rsu-key``) acts only on advisories that verify;
* a vehicle may sign its states with its own key (``apg fleet|obu --signing-key``);
  an RSU given the vehicles' public keys (``--signing-state-keys``, a JWK set whose
  entries may list the vehicles a key speaks for: a gateway's) takes only states
  that verify under a key allowed for their ``vehicle_id``.  Without that set a signed
  state is taken as it comes, its signature unchecked, so vehicles can begin to sign
  before the RSU requires it.

On Redis, where one stream carries every vehicle's states, the signature is what tells
one vehicle from another.  ``cryptography`` does the Ed25519 arithmetic.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

__all__ = [
    "KeySet",
    "SignatureError",
    "Signer",
    "is_signed",
    "load_public_key",
    "new_key",
    "peek",
    "public_jwk",
    "unwrap",
    "verify",
]

_PREFIX = b"eyJ"  # base64url of '{"': every JWS header starts so
MAX_HEADER_BYTES = 256


class SignatureError(ValueError):
    """A signed message that does not verify, or a key file that does not load.
    ``reason``: ``bad_signature`` (no such key, a wrong signature, a malformed JWS) or
    ``unsigned`` (a plain message where a signature is required)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def _b64e(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode("ascii")


def _b64d(text: str | bytes) -> bytes:
    raw = text.encode("ascii") if isinstance(text, str) else text
    if b"=" in raw or b"+" in raw or b"/" in raw:
        raise ValueError("not base64url without padding")
    data = base64.urlsafe_b64decode(raw + b"=" * (-len(raw) % 4))
    if _b64e(data).encode("ascii") != raw:  # unused low bits set: one value, one text
        raise ValueError("not the canonical base64url of its bytes")
    return data


def is_signed(payload: bytes) -> bool:
    """Whether ``payload`` is a JWS (a plain JSON message starts with ``{``)."""
    return payload[:3] == _PREFIX


# --- keys ---------------------------------------------------------------------------


def new_key(kid: str) -> dict[str, str]:
    """A fresh Ed25519 private key as a JWK (``kty`` OKP, ``crv`` Ed25519, ``d``, ``x``)."""
    from cryptography.hazmat.primitives import serialization

    key = Ed25519PrivateKey.generate()
    d = key.private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                          serialization.NoEncryption())  # fmt: skip
    return {"kty": "OKP", "crv": "Ed25519", "kid": kid, "d": _b64e(d), "x": _public_x(key)}


def _public_x(key: Ed25519PrivateKey) -> str:
    from cryptography.hazmat.primitives import serialization

    raw = key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return _b64e(raw)


def public_jwk(jwk: Mapping[str, Any]) -> dict[str, Any]:
    """The public half of a JWK (``d`` left out)."""
    return {k: v for k, v in jwk.items() if k != "d"}


def _okp(jwk: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(jwk, Mapping) or jwk.get("kty") != "OKP" or jwk.get("crv") != "Ed25519":
        raise SignatureError("bad_key", f"{where}: not an Ed25519 JWK (kty OKP, crv Ed25519)")
    if not isinstance(jwk.get("kid"), str) or not jwk["kid"]:
        raise SignatureError("bad_key", f"{where}: the JWK has no kid")
    return jwk


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise SignatureError("bad_key", f"{what} {path}: {exc}") from exc


@dataclass(frozen=True)
class Signer:
    """Signs payloads with one private key, under its ``kid``."""

    kid: str
    key: Ed25519PrivateKey = field(repr=False)

    @classmethod
    def from_jwk(cls, jwk: Mapping[str, Any], where: str = "JWK") -> Signer:
        jwk = _okp(jwk, where)
        try:
            key = Ed25519PrivateKey.from_private_bytes(_b64d(jwk["d"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise SignatureError("bad_key", f"{where}: no valid private key d ({exc})") from exc
        return cls(jwk["kid"], key)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Signer:
        """A private JWK file (``apg pki`` writes ``<name>.jwk``)."""
        return cls.from_jwk(_read_json(Path(path), "signing key"), str(path))

    def sign(self, payload: bytes) -> bytes:
        """The JWS compact serialization of ``payload``."""
        header = _b64e(json.dumps({"alg": "EdDSA", "kid": self.kid}, separators=(",", ":"))
                       .encode())  # fmt: skip
        signing_input = f"{header}.{_b64e(payload)}".encode("ascii")
        return signing_input + b"." + _b64e(self.key.sign(signing_input)).encode("ascii")


def load_public_key(path: str | os.PathLike[str]) -> KeySet:
    """One public JWK file (the RSU's ``rsu.pub.jwk``) as a key set of one."""
    jwk = _okp(_read_json(Path(path), "public key"), str(path))
    return KeySet.of([jwk])


@dataclass(frozen=True)
class KeySet:
    """Public keys by ``kid``, each with the ids it may speak for: a vehicle's own (its
    ``kid``), or a gateway's list (``vehicles`` in its JWK)."""

    keys: Mapping[str, Ed25519PublicKey]
    speaks_for: Mapping[str, frozenset[str]]

    @classmethod
    def of(cls, jwks: Iterable[Mapping[str, Any]], where: str = "key set") -> KeySet:
        keys: dict[str, Ed25519PublicKey] = {}
        speaks: dict[str, frozenset[str]] = {}
        for k, raw in enumerate(jwks):
            jwk = _okp(raw, f"{where}, key {k}")
            kid = jwk["kid"]
            if kid in keys:
                raise SignatureError("bad_key", f"{where}: kid {kid!r} twice")
            try:
                keys[kid] = Ed25519PublicKey.from_public_bytes(_b64d(jwk["x"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise SignatureError("bad_key", f"{where}: kid {kid!r} has no valid x") from exc
            vehicles = jwk.get("vehicles", [kid])
            if not isinstance(vehicles, list) or not all(isinstance(v, str) for v in vehicles):
                raise SignatureError("bad_key", f"{where}: kid {kid!r}: vehicles is no list of ids")
            speaks[kid] = frozenset(vehicles)
        return cls(keys, speaks)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> KeySet:
        """A JWK set file ``{"keys": [...]}`` (``apg pki`` writes ``state-keys.jwks``)."""
        doc = _read_json(Path(path), "key set")
        if not isinstance(doc, dict) or not isinstance(doc.get("keys"), list):
            raise SignatureError("bad_key", f'key set {path}: expected {{"keys": [...]}}')
        return cls.of(doc["keys"], str(path))

    def may_speak_for(self, kid: str, vehicle_id: str) -> bool:
        return vehicle_id in self.speaks_for.get(kid, frozenset())


def peek(payload: bytes, max_bytes: int) -> tuple[str, bytes, bytes, bytes]:
    """Split a JWS into (kid, signing input, signature, payload) without checking the
    signature; raise :class:`SignatureError` (``bad_signature``) if it is no JWS of ours."""
    if len(payload) > max_bytes:
        raise SignatureError("bad_signature", f"a JWS of {len(payload)} bytes")
    parts = payload.split(b".")
    if len(parts) != 3 or len(parts[0]) > MAX_HEADER_BYTES:
        raise SignatureError("bad_signature", "not a JWS compact serialization")
    try:
        header = json.loads(_b64d(parts[0]))
        body, sig = _b64d(parts[1]), _b64d(parts[2])
    except ValueError as exc:
        raise SignatureError("bad_signature", f"a malformed JWS: {exc}") from exc
    if not isinstance(header, dict) or header.get("alg") != "EdDSA":
        raise SignatureError("bad_signature", "the JWS is not alg EdDSA")
    kid = header.get("kid")
    if not isinstance(kid, str):
        raise SignatureError("bad_signature", "the JWS header has no kid")
    return kid, parts[0] + b"." + parts[1], sig, body


def unwrap(payload: bytes, keys: KeySet | None, max_bytes: int = 1 << 20) -> bytes:
    """The message a vehicle acts on: with ``keys``, the signed bytes of a JWS that
    verifies under them (:func:`verify`); without, a JWS unwrapped unchecked and a
    plain message as it is.  :class:`SignatureError` otherwise."""
    if keys is not None:
        return verify(payload, keys, max_bytes)[1]
    return peek(payload, max_bytes)[3] if is_signed(payload) else payload


def verify(payload: bytes, keys: KeySet, max_bytes: int = 1 << 20) -> tuple[str, bytes]:
    """The signer's ``kid`` and the signed bytes of a JWS that verifies under ``keys``;
    :class:`SignatureError` otherwise (``unsigned`` for a plain message)."""
    if not is_signed(payload):
        raise SignatureError("unsigned", "a message without a signature")
    kid, signing_input, sig, body = peek(payload, max_bytes)
    key = keys.keys.get(kid)
    if key is None:
        raise SignatureError("bad_signature", f"signed by an unknown key {kid!r}")
    try:
        key.verify(sig, signing_input)
    except InvalidSignature:
        raise SignatureError(
            "bad_signature", f"a signature of {kid!r} that does not verify"
        ) from None
    return kid, body
