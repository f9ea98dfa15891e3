"""Argument types and argument groups that several commands share."""

from __future__ import annotations

import argparse

__all__ = ["float_list", "humans", "int_list", "rate", "scenario_arguments"]


def int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from exc
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError("vehicle counts must be positive")
    return values


def float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not values or min(values) < 0 or max(values) > 1:
        raise argparse.ArgumentTypeError("penetration rates lie in [0, 1]")
    return values


def humans(text: str) -> str:
    """A human population: a name of ``clients.humans.POPULATIONS`` or a .json file,
    checked here so that a typo fails before any case runs."""
    from clients.humans import population

    try:
        population(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return text


def rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError("a penetration rate lies in [0, 1]")
    return value


def scenario_arguments(parser: argparse.ArgumentParser, *, duration: float) -> None:
    parser.add_argument("--vehicles", type=int, default=8, help="vehicles (default 8)")
    parser.add_argument(
        "--penetration", type=rate, default=0.5, help="CAV share in [0, 1] (default 0.5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the scenario's seed (default 0)")
    parser.add_argument(
        "--duration", type=float, default=duration, help=f"at most this long [s] ({duration:g})"
    )
