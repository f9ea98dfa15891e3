"""Settings of the RSU daemon: one pydantic-settings class, built once by the command.

Precedence: a command-line flag, then its ``APG_*`` environment variable, then the
default.  Every field has a flag (``rsu_id`` -> ``--rsu-id``) and a variable
(``rsu_id`` -> ``APG_RSU_ID``); :func:`add_arguments` adds the flags to a parser and
:func:`settings_from_args` builds the settings from the parsed flags, turning any
invalid value into :class:`~service.errors.Fatal` with one ``--flag: problem`` line
per error.  Validation fails fast: a setting the daemon cannot run with (a budget that
does not fit in the tick, an endpoint Zenoh would refuse, no bus at all) stops it at
start, not at its first tick.

List settings (the Zenoh endpoints) take a JSON list or a comma-separated string from
the environment, and repeated or comma-separated flags on the command line; an empty
string gives the empty list.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict, SettingsError

from service.errors import Fatal
from service.messages import MAX_BATCH_BYTES, MAX_MESSAGE_BYTES, Identifier

__all__ = [
    "PLANNERS",
    "ZENOH_PROTOCOLS",
    "PlannerName",
    "Settings",
    "add_arguments",
    "settings_from_args",
]

PlannerName = Literal["apg", "fcfs", "pidm", "idfst", "cgame", "mcts", "tsc", "mapf"]
"""The planners the daemon can run: the APG and the baselines (solver.baselines)."""
PLANNERS: tuple[PlannerName, ...] = get_args(PlannerName)

ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
"""Zenoh link protocols accepted in an endpoint."""

ENV_PREFIX = "APG_"

# proto/host:port with an IPv4 address, a host name or a bracketed IPv6 address, then
# Zenoh's optional ?metadata and #configuration; unixsock-stream takes a path instead.
_HOST = r"\[[0-9A-Fa-f:.]+(?:%[\w.-]+)?\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?"
_INET_PROTOCOLS = "|".join(p for p in ZENOH_PROTOCOLS if p != "unixsock-stream")
_INET_ENDPOINT = re.compile(rf"^(?:{_INET_PROTOCOLS})/(?:{_HOST}):(\d{{1,5}})(?:[?#]\S*)?$")
_UNIX_ENDPOINT = re.compile(r"^unixsock-stream/[^?#\s]+(?:[?#]\S*)?$")
_REDIS_SCHEMES = ("redis://", "rediss://", "unix://")

# Model-level errors have no field of their own: the flags they are reported against.
_DEFAULT_TICK_HZ = 10.0
_DEFAULT_BUDGET_FRACTION = 0.9  # of the tick period, when no budget is given

_CHECK_FLAGS = {
    "solve_budget_too_long": ("solve_budget_ms", "tick_hz"),
    "no_transport": ("zenoh", "redis_url"),
}

_METAVARS = {
    "rsu_id": "ID",
    "map": "PATH",
    "zenoh_listen": "ENDPOINT",
    "zenoh_connect": "ENDPOINT",
    "redis_url": "URL",
    "http_host": "HOST",
    "http_port": "PORT",
    "tick_hz": "HZ",
    "solve_budget_ms": "MS",
    "stale_after_s": "S",
    "planner": "{" + ",".join(PLANNERS) + "}",
    "state_stream_maxlen": "N",
    "plan_history": "N",
    "max_message_bytes": "BYTES",
    "log_interval_s": "S",
}
_LIST_FIELDS = ("zenoh_listen", "zenoh_connect")
# the connection defaults of every command: a lone RSU on this machine
DEFAULT_ZENOH_LISTEN = "tcp/127.0.0.1:7447"  # a lone RSU's endpoint (loopback only)
DEFAULT_ZENOH_CONNECT = DEFAULT_ZENOH_LISTEN  # where a vehicle finds it
DEFAULT_REDIS_URL = "redis://127.0.0.1:6379/0"
DEFAULT_HTTP_HOST = "127.0.0.1"
DEFAULT_HTTP_PORT = 8000
DEFAULT_HTTP_URL = f"http://{DEFAULT_HTTP_HOST}:{DEFAULT_HTTP_PORT}"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _env_var(name: str) -> str:
    return ENV_PREFIX + name.upper()


def _check_endpoint(endpoint: str) -> str:
    match = _INET_ENDPOINT.match(endpoint)
    if match is not None and int(match.group(1)) <= 65535:
        return endpoint
    if _UNIX_ENDPOINT.match(endpoint) is not None:
        return endpoint
    raise ValueError(
        f"{endpoint!r} is not a Zenoh endpoint: expected proto/host:port with proto one of "
        f"{', '.join(ZENOH_PROTOCOLS[:-1])} and port 0-65535 (e.g. tcp/127.0.0.1:7447), "
        "or unixsock-stream/PATH"
    )


class Settings(BaseSettings):
    """Everything the RSU daemon is configured with (see the module docstring)."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid")

    rsu_id: Identifier = Field(
        default="rsu1",
        description="This RSU's id, in every key expression, Redis key and message.",
    )
    map: Path | None = Field(
        default=None,
        description="Intersection map JSON (deploy/maps/ format); none = the built-in map.",
    )
    zenoh: bool = Field(default=True, description="Use the Zenoh transport.")
    zenoh_listen: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447 "
        "(repeat, or separate by commas); with neither this nor --zenoh-connect the RSU "
        f"listens on {DEFAULT_ZENOH_LISTEN}.",
    )
    zenoh_connect: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Zenoh endpoints (routers or peers) to connect to, e.g. "
        "tcp/10.0.0.2:7447 (repeat, or separate by commas).",
    )
    redis_url: str | None = Field(
        default=DEFAULT_REDIS_URL,
        description="Redis to use as a transport (redis://, rediss:// or unix://); "
        "'none' for no Redis.",
    )
    http_host: str = Field(
        default=DEFAULT_HTTP_HOST, min_length=1, description="Address the HTTP API binds to."
    )
    http_port: int = Field(
        default=DEFAULT_HTTP_PORT,
        ge=0,
        le=65535,
        description="Port of the HTTP API (0 = any free port).",
    )
    tick_hz: float = Field(
        default=_DEFAULT_TICK_HZ, gt=0.0, le=50.0, description="Planning rate [Hz], 0 < rate <= 50."
    )
    solve_budget_ms: float = Field(
        default=_DEFAULT_BUDGET_FRACTION * 1000.0 / _DEFAULT_TICK_HZ,
        gt=0.0,
        description="Time the planner gets per tick before fallback advisories go out [ms]; "
        "below the tick period.",
    )
    stale_after_s: float = Field(
        default=1.0, gt=0.0, description="A vehicle not heard from for this long is dropped [s]."
    )
    planner: PlannerName = Field(default="apg", description="The planner to run each tick.")
    state_stream_maxlen: int = Field(
        default=10000, ge=100, description="Bound of the Redis state stream [entries]."
    )
    plan_history: int = Field(
        default=600, ge=1, description="Plans kept for the API's history [plans]."
    )
    max_message_bytes: int = Field(
        default=MAX_MESSAGE_BYTES,
        ge=1024,
        le=MAX_BATCH_BYTES,
        description="Largest single state message accepted [bytes].",
    )
    log_interval_s: float = Field(
        default=1.0,
        gt=0.0,
        description="Interval of the status log line and of per-sender reject logs [s].",
    )

    @property
    def tick_period_s(self) -> float:
        """Time between ticks [s]."""
        return 1.0 / self.tick_hz

    @field_validator("map")
    @classmethod
    def _map_exists(cls, path: Path | None) -> Path | None:
        if path is None:
            return None
        if not path.exists():
            raise ValueError(f"no such file: {str(path)!r}")
        if not path.is_file():
            raise ValueError(f"{str(path)!r} is not a file")
        return path

    @field_validator(*_LIST_FIELDS, mode="before")
    @classmethod
    def _split_endpoints(cls, value: Any) -> Any:
        """A JSON list or a comma-separated string; list items may hold commas too."""
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                try:
                    return json.loads(text)
                except json.JSONDecodeError as exc:
                    raise ValueError(f"not a JSON list: {exc.msg}") from None
            value = [text]
        if isinstance(value, list | tuple):
            parts: list[str] = []
            for item in value:
                if not isinstance(item, str):
                    return value  # the list[str] type reports it
                parts.extend(p.strip() for p in item.split(",") if p.strip())
            return parts
        return value

    @field_validator(*_LIST_FIELDS)
    @classmethod
    def _endpoints_valid(cls, endpoints: list[str]) -> list[str]:
        return [_check_endpoint(e) for e in endpoints]

    @field_validator("redis_url", mode="before")
    @classmethod
    def _redis_none(cls, value: Any) -> Any:
        if isinstance(value, str) and value.strip().lower() == "none":
            return None
        return value

    @field_validator("redis_url")
    @classmethod
    def _redis_scheme(cls, url: str | None) -> str | None:
        if url is not None and not url.startswith(_REDIS_SCHEMES):
            raise ValueError(
                f"{url!r} must start with {', '.join(_REDIS_SCHEMES)} (or be 'none' for no Redis)"
            )
        return url

    @model_validator(mode="before")
    @classmethod
    def _budget_follows_rate(cls, data: Any) -> Any:
        """No budget given: 90% of the tick period, so that a new rate alone is valid."""
        if isinstance(data, dict) and data.get("solve_budget_ms") is None:
            try:
                tick_hz = float(data.get("tick_hz", _DEFAULT_TICK_HZ))
            except (TypeError, ValueError):
                return data  # the field reports it
            if tick_hz > 0.0 and math.isfinite(tick_hz):
                return {**data, "solve_budget_ms": _DEFAULT_BUDGET_FRACTION * 1000.0 / tick_hz}
        return data

    @model_validator(mode="after")
    def _coherent(self) -> Settings:
        period_ms = 1000.0 / self.tick_hz
        if self.solve_budget_ms >= period_ms:
            raise PydanticCustomError(
                "solve_budget_too_long",
                f"the solve budget {self.solve_budget_ms:g} ms must be below the tick period "
                f"{period_ms:g} ms (1000 / tick_hz {self.tick_hz:g}); lower the budget "
                "or the rate",
            )
        if not self.zenoh and self.redis_url is None:
            raise PydanticCustomError(
                "no_transport",
                "no bus: enable Zenoh (--zenoh) or give --redis-url",
            )
        return self


def _default_text(name: str) -> str:
    if name == "solve_budget_ms":
        return f"{_DEFAULT_BUDGET_FRACTION:.0%} of the tick period"
    default = Settings.model_fields[name].get_default(call_default_factory=True)
    if default is None or default == []:
        return "none"
    if isinstance(default, bool):
        return "on" if default else "off"
    return str(default)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per setting to ``parser``, in a group of their own.

    Every flag defaults to ``None`` (not given), so :func:`settings_from_args` lets
    only the flags given override the environment and the defaults.
    """
    group = parser.add_argument_group(
        "RSU settings",
        f"Each flag overrides its {ENV_PREFIX}* environment variable, which overrides the default.",
    )
    for name, field in Settings.model_fields.items():
        help_text = f"{field.description} Default: {_default_text(name)}; env {_env_var(name)}."
        help_text = help_text.replace("%", "%%")  # argparse %-formats help
        if name == "zenoh":
            group.add_argument(
                _flag(name),
                dest=name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=help_text,
            )
        elif name in _LIST_FIELDS:
            group.add_argument(
                _flag(name),
                dest=name,
                action="append",
                default=None,
                metavar=_METAVARS[name],
                help=help_text,
            )
        else:
            group.add_argument(
                _flag(name), dest=name, default=None, metavar=_METAVARS[name], help=help_text
            )


def _problems(exc: ValidationError) -> list[str]:
    lines = []
    for err in exc.errors(include_url=False):
        loc = err["loc"]
        names = (str(loc[0]),) if loc else _CHECK_FLAGS.get(err["type"], ())
        flags = ", ".join(_flag(n) for n in names) or "settings"
        lines.append(f"{flags}: {err['msg'].removeprefix('Value error, ')}")
    return lines


def settings_from_args(ns: argparse.Namespace) -> Settings:
    """The settings from parsed flags (see :func:`add_arguments`), the environment and
    the defaults, in that order of precedence; raise :class:`Fatal` if invalid."""
    overrides: dict[str, Any] = {}
    for name in Settings.model_fields:
        value = getattr(ns, name, None)
        if value is not None:
            overrides[name] = value
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        lines = "\n".join(f"  {line}" for line in _problems(exc))
        raise Fatal(
            f"invalid settings (a flag or its {ENV_PREFIX}* environment variable):\n{lines}"
        ) from exc
    except SettingsError as exc:
        raise Fatal(f"invalid settings in the environment: {exc}") from exc
