"""Who may use the HTTP API: bearer tokens with scopes, from a file the deployment owns.

A token file (``--http-tokens-file``) is JSON::

    {"tokens": [
      {"name": "ops-1",  "sha256": "<hex>", "scopes": ["read"]},
      {"name": "cav-07", "sha256": "<hex>", "scopes": ["vehicle"], "vehicle_id": "cav-07"},
      {"name": "admin",  "sha256": "<hex>", "scopes": ["admin"]}
    ]}

It holds each token's SHA-256, never the token, so the file can be read without
giving a token away; ``apg token`` makes a token and its entry.  The scopes:

* ``read``: every ``GET``, the WebSocket and ``/metrics``;
* ``vehicle``: ``POST /v1/states`` for its own ``vehicle_id`` only (another vehicle's
  state in its batch is rejected as ``wrong_sender``, as on a Zenoh key);
* ``admin``: everything, states of any vehicle included.

A request without a token is a 401 (with ``WWW-Authenticate: Bearer``), one whose
token is unknown a 401, one whose token lacks the scope a 403; each with a clear body.
``/v1/health`` stays open: it is the liveness probe.  A WebSocket client that cannot
set a header (a browser) may pass the token as ``?access_token=``.  Tokens are never
logged; a failed attempt is logged with the token's name when it has one, and counted.

Without a token file the API is open to anyone who reaches it: the RSU starts so only
with ``--insecure`` (``Settings.open_ingresses``), and logs it.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from service import keys

__all__ = ["OPEN", "SCOPES", "AuthError", "Principal", "TokenStore", "new_token"]

Scope = Literal["read", "vehicle", "admin"]
SCOPES: tuple[Scope, ...] = ("read", "vehicle", "admin")


@dataclass(frozen=True)
class Principal:
    """Who a request comes from: a token's name, its scopes, its vehicle (if any)."""

    name: str
    scopes: frozenset[str]
    vehicle_id: str | None = None

    def may(self, scope: Scope) -> bool:
        return "admin" in self.scopes or scope in self.scopes


OPEN = Principal("anonymous", frozenset({"admin"}))
"""Everyone, when no token file is configured."""


class AuthError(Exception):
    """A request the API refuses: ``status`` 401 (no or unknown token) or 403."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class TokenStore:
    """The tokens of a token file (see the module docstring)."""

    def __init__(self, entries: list[Principal], digests: list[str]) -> None:
        self._by_digest = dict(zip(digests, entries, strict=True))

    @classmethod
    def load(cls, path: Path) -> TokenStore:
        """Read ``path``; ``ValueError`` naming the entry at fault for a bad file."""
        try:
            doc = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"token file {path}: {exc}") from None
        items = doc.get("tokens") if isinstance(doc, dict) else None
        if not isinstance(items, list):
            raise ValueError(f'token file {path}: expected {{"tokens": [...]}}')
        entries, digests = [], []
        for k, item in enumerate(items):
            entries.append(_entry(path, k, item))
            digests.append(str(item["sha256"]).lower())
        if len(set(digests)) != len(digests):
            raise ValueError(f"token file {path}: a token is listed twice")
        return cls(entries, digests)

    def __len__(self) -> int:
        return len(self._by_digest)

    def check(self, token: str | None, scope: Scope) -> Principal:
        """The principal of ``token`` if it has ``scope``; else :class:`AuthError`."""
        if not token:
            raise AuthError(401, "a bearer token is required (Authorization: Bearer <token>)")
        digest = _digest(token)
        found = None
        for known, principal in self._by_digest.items():  # compare every one: constant time
            if hmac.compare_digest(known, digest):
                found = principal
        if found is None:
            raise AuthError(401, "unknown token")
        if not found.may(scope):
            raise AuthError(403, f"token {found.name!r} has no {scope!r} scope")
        return found


def _entry(path: Path, k: int, item: Any) -> Principal:
    where = f"token file {path}, entry {k}"
    if not isinstance(item, dict):
        raise ValueError(f"{where}: expected an object")
    name, digest, scopes = item.get("name"), item.get("sha256"), item.get("scopes")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: needs a name")
    if not isinstance(digest, str) or len(digest) != 64:
        raise ValueError(f"{where} ({name}): sha256 must be 64 hex digits")
    try:
        int(digest, 16)
    except ValueError:
        raise ValueError(f"{where} ({name}): sha256 must be 64 hex digits") from None
    if not isinstance(scopes, list) or not scopes or not set(scopes) <= set(SCOPES):
        raise ValueError(f"{where} ({name}): scopes must be some of {list(SCOPES)}")
    vid = item.get("vehicle_id")
    if "vehicle" in scopes:
        if vid is None:
            raise ValueError(f"{where} ({name}): a vehicle token needs its vehicle_id")
        keys.check_id(vid, "vehicle_id")
    return Principal(name, frozenset(scopes), vid)


def new_token(name: str, scopes: list[str], vehicle_id: str | None = None) -> dict[str, Any]:
    """A fresh random token and its token-file entry: ``{"token": ..., "entry": ...}``."""
    token = secrets.token_urlsafe(32)
    entry: dict[str, Any] = {"name": name, "sha256": _digest(token), "scopes": scopes}
    if vehicle_id is not None:
        entry["vehicle_id"] = vehicle_id
    _entry(Path("<new>"), 0, entry)  # the same checks as loading it
    return {"token": token, "entry": entry}
