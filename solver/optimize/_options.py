"""Typed options: each method's options are a frozen dataclass, built from the mapping a
caller passes; a key the method does not know is refused (scipy's
``_check_unknown_options``, which warns where this raises: a misspelt option would
otherwise be a silent default)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["check_unknown_options", "coerce", "options_from"]

T = TypeVar("T")


def check_unknown_options(method: str, known: type, options: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` naming every key of ``options`` that is not a field of the
    options class ``known``, and the keys it has."""
    names = [f.name for f in dataclasses.fields(known)]
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise ValueError(
            f"unknown option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))} for method {method!r}; "
            f"known: {', '.join(sorted(names))}"
        )


def options_from(method: str, cls: type[T], options: object) -> T:
    """``options`` as an instance of ``cls``: None gives the defaults, an instance is
    kept, a mapping overrides the defaults after :func:`check_unknown_options`."""
    if options is None:
        return cls()
    if isinstance(options, cls):
        return options
    if not isinstance(options, Mapping):
        raise TypeError(f"options for {method!r} must be a mapping or {cls.__name__}")
    check_unknown_options(method, cls, options)
    return cls(**options)


def coerce(
    obj: object,
    *,
    ints: tuple[str, ...] = (),
    floats: tuple[str, ...] = (),
    optional_floats: tuple[str, ...] = (),
    bools: tuple[str, ...] = (),
) -> None:
    """Convert the named fields of the frozen dataclass ``obj`` in place (from its
    ``__post_init__``): ``int()``, ``float()``, ``float()`` unless None, ``bool()``."""
    for names, conv in ((ints, int), (floats, float), (bools, bool)):
        for name in names:
            object.__setattr__(obj, name, conv(getattr(obj, name)))
    for name in optional_floats:
        value = getattr(obj, name)
        if value is not None:
            object.__setattr__(obj, name, float(value))
