"""The ``apg`` command: its parser assembled from one module per command group.

``apg rsu`` (:mod:`apg.rsu`), ``apg fleet`` and ``apg obu`` (:mod:`apg.vehicles`),
``apg demo`` (:mod:`apg.demo`), ``apg experiment ...`` (:mod:`apg.experiment`),
``apg field`` (:mod:`apg.field`), ``apg sumo`` (:mod:`apg.sumo`) and ``apg bench ...``
(:mod:`apg.bench`).  Each module
adds its parsers and sets the function that runs them (``run``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from apg import bench, demo, experiment, field, pki, rsu, sumo, vehicles
from lab.numerics import is_reference, reference_env

__all__ = ["main", "parser"]

REFERENCE_COMMANDS = ("experiment", "field")  # they write committed results


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="apg", description="APG-RSU: the Adaptive Potential Game RSU"
    )
    sub = top.add_subparsers(dest="command", required=True)
    rsu.add_parser(sub)
    vehicles.add_parsers(sub)
    bench.add_parser(sub)
    experiment.add_parser(sub)
    field.add_parser(sub)
    demo.add_parser(sub)
    pki.add_parser(sub)
    sumo.add_parser(sub)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command ``argv`` (default the process's own arguments).  As the process's
    entry point (``argv`` None), ``apg experiment`` and ``apg field`` first re-run
    themselves in the reference numerics (:mod:`lab.numerics`), so that their cases come
    out as on any other machine; called with ``argv`` (tests, embedding) it runs in the caller's."""
    args = parser().parse_args(argv)
    if argv is None and args.command in REFERENCE_COMMANDS and not is_reference():
        python = sys.executable
        os.execve(python, [python, "-m", "apg", *sys.argv[1:]], reference_env())
    code: int = args.run(args)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
