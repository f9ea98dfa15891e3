"""The service's errors, in two tiers (as SUMO's traci separates them).

* :class:`Rejected` is recoverable: one bad or stale message.  The caller counts it by
  ``reason``, logs it (once per sender per interval), drops the message and, over HTTP,
  answers 4xx; the tick goes on.
* :class:`UnknownVehicle` and :class:`NoPlanYet` are recoverable lookups that found
  nothing (over HTTP a 404 and a 503).
* :class:`Fatal` is not: the configuration is invalid or a transport is lost after its
  retries.  It reaches the command, which prints it and exits non-zero.

Library exceptions (pydantic, zenoh, redis) are translated into these at the module
that calls the library; nothing else in the service catches a library's exception.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = [
    "REJECT_REASONS",
    "Fatal",
    "NoPlanYet",
    "RejectReason",
    "Rejected",
    "TransportError",
    "UnknownVehicle",
]

RejectReason = Literal[
    "oversized",  # larger than the byte limit (checked before parsing)
    "malformed_json",  # not UTF-8 JSON, or not a JSON object (or array of them)
    "invalid",  # JSON, but not a valid message of the schema
    "unsupported_version",  # a schema_version this RSU does not speak
    "stale_seq",  # seq not after the last accepted one of the vehicle
    "off_map",  # the pose matches no route of its entry/exit intent on the map
    "implausible",  # a time, seq or motion no real vehicle could report (misbehaviour)
    "quarantined",  # from a vehicle held out for repeated implausible states
    "wrong_sender",  # a state under another id than the one its transport vouches for
    "rate_limited",  # more states from one vehicle id than --registry-max-rate-hz allows
    "capacity",  # a new vehicle while the RSU tracks --registry-max-tracked farther ones
    "unsigned",  # no signature, where --signing-state-keys requires one
    "bad_signature",  # a signature that does not verify, by an unknown key, or no JWS
]
"""Why a message was rejected: a small fixed set, usable as a metrics label."""

REJECT_REASONS: tuple[RejectReason, ...] = get_args(RejectReason)


class Rejected(Exception):
    """A recoverable bad message: count it by ``reason``, log it, drop it.

    ``detail`` is for people: it names the offending field(s) and why.  ``vehicle_id``
    is the sender's id when it could be read from the message, else ``None``.
    """

    def __init__(self, reason: RejectReason, detail: str, vehicle_id: str | None = None) -> None:
        if reason not in REJECT_REASONS:
            raise ValueError(f"unknown reject reason {reason!r}; expected one of {REJECT_REASONS}")
        super().__init__(reason, detail, vehicle_id)
        self.reason: RejectReason = reason
        self.detail = detail
        self.vehicle_id = vehicle_id

    def __str__(self) -> str:
        return f"{self.reason}: {self.detail}"

    def __repr__(self) -> str:
        return f"Rejected({self.reason!r}, {self.detail!r}, vehicle_id={self.vehicle_id!r})"


class UnknownVehicle(LookupError):
    """No vehicle of that id is known to this RSU."""


class NoPlanYet(LookupError):
    """The RSU has not run its first tick."""


class Fatal(Exception):
    """The service cannot go on (invalid configuration, transport lost): exit non-zero."""


class TransportError(Fatal):
    """A transport (Zenoh, Redis) failed and its retries are exhausted."""
