"""``apg rsu``: the daemon, configured from its flags and ``APG_*`` variables."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from service.auth import SCOPES, new_token
from service.config import add_arguments, settings_from_args
from service.errors import Fatal

__all__ = ["add_parser", "run", "run_token"]


def add_parser(sub: Any) -> None:
    rsu = sub.add_parser(
        "rsu",
        help="the RSU daemon: states in over Zenoh/Redis/HTTP, advisories out every tick",
        description=(
            "Gathers vehicle states over Zenoh and/or Redis (and POST /v1/states), runs the "
            "APG planner every tick, publishes advisories and plans, serves the REST and "
            "WebSocket API. Every option is also an APG_* environment variable; a flag wins."
        ),
    )
    add_arguments(rsu)
    rsu.set_defaults(run=run)
    token = sub.add_parser(
        "token",
        help="make a bearer token for the RSU's HTTP API, and its --http-tokens-file entry",
        description=(
            "Prints one JSON document: the token (give it to its holder; it is shown once) "
            "and the entry to add to the RSU's token file (it holds the token's SHA-256, "
            "not the token). Scopes: read (GETs, WebSocket, /metrics), vehicle (POST its "
            "own states; needs --vehicle-id), admin (everything)."
        ),
    )
    token.add_argument("--name", required=True, help="who holds it, for the logs")
    token.add_argument("--scope", action="append", required=True, choices=SCOPES,
                       help="repeat for several")  # fmt: skip
    token.add_argument("--vehicle-id", help="the vehicle a vehicle token posts for")
    token.set_defaults(run=run_token)


def run_token(args: argparse.Namespace) -> int:
    try:
        doc = new_token(args.name, sorted(set(args.scope)), args.vehicle_id)
    except ValueError as exc:
        print(f"apg token: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
    )
    try:
        from service.server import serve  # the whole daemon: loaded to run it, not to parse

        return serve(settings_from_args(args))
    except Fatal as exc:
        print(f"apg rsu: {exc}", file=sys.stderr)
        return 1
