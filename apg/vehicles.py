"""``apg fleet`` and ``apg obu``: the vehicles' side on a real transport.

The command builds the transport (a ``service.bus`` vehicle link) and hands it to the
fleet or the on-board unit, which never import one (DESIGN.md section 1)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from apg.console import emit, fleet_line, stderr
from apg.options import scenario_arguments
from clients.obu import VIAS, Obu, advisory_line
from clients.wire import Link
from service.config import DEFAULT_HTTP_URL, DEFAULT_REDIS_URL, DEFAULT_ZENOH_CONNECT

if TYPE_CHECKING:  # the fleet and the map load when a command runs, not for its parser
    from clients.fleet import Fleet, FleetSummary
    from clients.scenario import Scenario
    from lab.trial import Replay
    from solver.geometry import IntersectionMap

__all__ = ["add_parsers", "drive_fleet", "make_link", "scenario_of"]


def add_parsers(sub: Any) -> None:
    fleet = sub.add_parser(
        "fleet",
        help="virtual vehicles in real time over Zenoh or Redis, driving on the advisories",
        description=(
            "Runs a scenario (the paper's sampler, or --scenario FILE) as virtual vehicles: "
            "each publishes its state at 10 Hz, CAVs apply their advisories (and brake to "
            "stop before the next conflict zone without a valid one), humans drive their "
            "models. Ends when every vehicle has left the cooperation zone or --duration; "
            "exits 1 on a collision or a vehicle that did not clear."
        ),
    )
    fleet.add_argument("--rsu-id", default="rsu1", help="the RSU to talk to (default rsu1)")
    fleet.add_argument("--bus", choices=("zenoh", "redis"), default="zenoh")
    fleet.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to, repeatable (default {DEFAULT_ZENOH_CONNECT})",
    )
    fleet.add_argument(
        "--zenoh-listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on"
    )
    fleet.add_argument("--redis-url", default=DEFAULT_REDIS_URL, metavar="URL")
    _tls_arguments(fleet)
    fleet.add_argument("--map", metavar="PATH", help="intersection map JSON (default built in)")
    scenario_arguments(fleet, duration=120.0)
    fleet.add_argument("--scenario", metavar="FILE", help="a scenario file instead of the sampler")
    fleet.add_argument(
        "--leave-id",
        action="append",
        default=[],
        metavar="ID",
        help="an id left to a real vehicle: the fleet simulates none by that id (repeatable)",
    )
    fleet.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    fleet.set_defaults(run=run_fleet)

    obu = sub.add_parser(
        "obu",
        help="an on-board unit: one vehicle's advisories as JSON lines",
        description=(
            "Subscribes to --vehicle-id's advisories over Zenoh, Redis or the RSU's "
            "WebSocket and prints each as one JSON line (with age_ms, its age on "
            "arrival); reconnects when the RSU restarts."
        ),
    )
    obu.add_argument("--vehicle-id", required=True, metavar="ID")
    obu.add_argument("--via", choices=VIAS, default="zenoh")
    obu.add_argument("--rsu-id", default="rsu1")
    obu.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help=f"repeatable (default {DEFAULT_ZENOH_CONNECT})",
    )
    obu.add_argument("--redis-url", default=DEFAULT_REDIS_URL, metavar="URL")
    _tls_arguments(obu)
    obu.add_argument("--url", default=DEFAULT_HTTP_URL, help="the RSU's HTTP API (ws)")
    obu.add_argument("--token", help="a bearer token of the RSU's (read scope), for ws")
    obu.add_argument("--count", type=int, metavar="N", help="exit after N advisories")
    obu.set_defaults(run=run_obu)


def _tls_arguments(parser: Any) -> None:
    parser.add_argument("--zenoh-tls-ca", metavar="PEM", help="the deployment's CA (apg pki)")
    parser.add_argument("--zenoh-tls-cert", metavar="PEM", help="this vehicle's certificate")
    parser.add_argument("--zenoh-tls-key", metavar="PEM", help="this vehicle's private key")
    parser.add_argument(
        "--signing-key",
        metavar="JWK",
        help="sign every state with this Ed25519 key (apg pki: <id>.jwk)",
    )
    parser.add_argument("--rsu-key", metavar="JWK",
                        help="act only on advisories signed by the RSU's key (apg pki: "
                        "rsu.pub.jwk); others are refused and counted")  # fmt: skip


def _keys(args: argparse.Namespace) -> tuple[Any, Any]:
    """The vehicle's signer and the RSU's public key, each None when not given."""
    from service.signing import KeySet, SignatureError, Signer, load_public_key

    try:
        signer = Signer.load(args.signing_key) if args.signing_key else None
        rsu_keys: KeySet | None = load_public_key(args.rsu_key) if args.rsu_key else None
    except SignatureError as exc:
        raise SystemExit(f"apg: {exc}") from None
    return signer, rsu_keys


def _tls_files(args: argparse.Namespace) -> tuple[str, str, str] | None:
    files = (args.zenoh_tls_ca, args.zenoh_tls_cert, args.zenoh_tls_key)
    if any(files) and not all(files):
        raise SystemExit("apg: give all of --zenoh-tls-ca, --zenoh-tls-cert and --zenoh-tls-key")
    return files if all(files) else None


def make_link(
    bus: str,
    rsu_id: str,
    *,
    zenoh_connect: Sequence[str] | None = None,
    zenoh_listen: Sequence[str] | None = None,
    redis_url: str = DEFAULT_REDIS_URL,
    tls: tuple[str, str, str] | None = None,
    keys: tuple[Any, Any] = (None, None),
) -> Link:
    """A vehicle's transport to RSU ``rsu_id``: Zenoh (connecting to the default endpoint
    unless told to listen or connect elsewhere; ``tls``: the CA, certificate and key
    for mutual TLS) or Redis; with signatures (``keys``: this vehicle's signer and the
    RSU's public key, either None), and signed advisories read either way."""
    from service.bus.signed import SignedLink

    inner: Any
    if bus == "zenoh":
        from service.bus.zenoh import ZenohLink, ZenohTls

        connect = list(zenoh_connect or ([] if zenoh_listen else [DEFAULT_ZENOH_CONNECT]))
        inner = ZenohLink(rsu_id, listen=list(zenoh_listen or []), connect=connect,
                          tls=None if tls is None else ZenohTls(*tls))  # fmt: skip
    else:
        from service.bus.redis import RedisLink

        inner = RedisLink(rsu_id, redis_url)
    return SignedLink(inner, signer=keys[0], rsu_keys=keys[1])


def scenario_of(args: argparse.Namespace) -> tuple[IntersectionMap, Scenario]:
    """The map and the scenario the flags name (a file, or the sampler's case)."""
    from clients.scenario import load_scenario, sample_scenario
    from solver.geometry import default_map, load_map

    imap = load_map(args.map) if getattr(args, "map", None) else default_map()
    if getattr(args, "scenario", None):
        return imap, load_scenario(imap, args.scenario)
    if args.vehicles < 1:
        raise ValueError("--vehicles must be at least 1")
    return imap, sample_scenario(imap, args.seed, args.vehicles, penetration=args.penetration)


async def drive_fleet(
    imap: IntersectionMap,
    scenario: Scenario,
    link: Link,
    *,
    seed: int,
    duration_s: float,
    leave_ids: Sequence[str] = (),
    progress: bool = True,
) -> tuple[Fleet, FleetSummary, Replay]:
    """Run the fleet on ``link`` (started and closed here) with a live status line."""
    from clients.fleet import Fleet
    from lab.trial import Replay

    fleet = Fleet(imap, scenario, link, seed=seed, duration_s=duration_s,
                  leave_ids=frozenset(leave_ids))  # fmt: skip
    await link.start()
    try:
        if progress:
            with stderr().status("fleet starting") as status:

                def show(f: Fleet) -> None:
                    p = f.progress()
                    status.update(
                        f"fleet t={f.world.t:5.1f} s  vehicles {p['vehicles']}  cleared "
                        f"{p['cleared']}  collisions {p['collisions']}  advisories "
                        f"{f.counts.received}"
                    )

                result = await fleet.run(show)
        else:
            result = await fleet.run()
    finally:
        await link.close()
    summary = fleet.summary(result)
    return fleet, summary, Replay(imap, fleet.scenario, result, "apg")


def run_fleet(args: argparse.Namespace) -> int:
    try:
        imap, scenario = scenario_of(args)
    except ValueError as exc:
        print(f"apg fleet: {exc}", file=sys.stderr)
        return 2
    link = make_link(args.bus, args.rsu_id, zenoh_connect=args.zenoh_connect,
                     zenoh_listen=args.zenoh_listen, redis_url=args.redis_url,
                     tls=_tls_files(args), keys=_keys(args))  # fmt: skip
    try:
        run = drive_fleet(imap, scenario, link, seed=args.seed, duration_s=args.duration,
                          leave_ids=args.leave_id)  # fmt: skip
        _, summary, _ = asyncio.run(run)
    except ValueError as exc:
        print(f"apg fleet: {exc}", file=sys.stderr)
        return 2
    doc = {**summary.to_dict(), "unverified_advisories": getattr(link, "unverified", 0)}
    emit(doc, args.json, lambda: fleet_line(doc))
    return 0 if summary.collisions == 0 and summary.cleared == summary.vehicles else 1


def run_obu(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    keys = _keys(args)
    if args.via == "ws":
        from service.signing import SignatureError
        from service.signing import unwrap as unwrap_signed

        def unwrap(raw: bytes) -> bytes:  # the WebSocket carries what the buses carry
            try:
                return unwrap_signed(raw, keys[1], 4 << 20)
            except SignatureError as exc:
                raise ValueError(str(exc)) from None

        obu = Obu(args.vehicle_id, url=args.url, token=args.token, unwrap=unwrap)
    else:
        link = make_link(args.via, args.rsu_id, zenoh_connect=args.zenoh_connect,
                         redis_url=args.redis_url, tls=_tls_files(args), keys=keys)  # fmt: skip
        obu = Obu(args.vehicle_id, link=link)

    def show(adv: Any) -> None:
        print(advisory_line(adv), flush=True)

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(obu.run(show, count=args.count))
    return 0
