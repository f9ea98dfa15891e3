"""The ``apg`` command: its parser assembled from one module per command group.

``apg rsu`` (:mod:`apg.rsu`), ``apg fleet`` and ``apg obu`` (:mod:`apg.vehicles`),
``apg demo`` (:mod:`apg.demo`), ``apg experiment ...`` (:mod:`apg.experiment`) and
``apg bench ...`` (:mod:`apg.bench`).  Each module adds its parsers and sets the
function that runs them (``run``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from apg import bench, demo, experiment, rsu, vehicles

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="apg", description="APG-RSU: the Adaptive Potential Game RSU"
    )
    sub = top.add_subparsers(dest="command", required=True)
    rsu.add_parser(sub)
    vehicles.add_parsers(sub)
    bench.add_parser(sub)
    experiment.add_parser(sub)
    demo.add_parser(sub)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    code: int = args.run(args)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
