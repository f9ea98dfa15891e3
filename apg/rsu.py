"""``apg rsu``: the daemon, configured from its flags and ``APG_*`` variables."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from service.config import add_arguments, settings_from_args
from service.errors import Fatal
from service.server import serve

__all__ = ["add_parser", "run"]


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


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
    )
    try:
        return serve(settings_from_args(args))
    except Fatal as exc:
        print(f"apg rsu: {exc}", file=sys.stderr)
        return 1
