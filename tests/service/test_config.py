"""The daemon's settings: defaults, APG_* variables, flags over variables, fail-fast errors."""

from __future__ import annotations

import argparse
import pathlib

import pytest

from service.config import PLANNERS, Settings, add_arguments, settings_from_args
from service.errors import Fatal
from solver.planning import METHODS


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="apg rsu")
    add_arguments(parser)
    return parser


def _settings(*argv: str) -> Settings:
    return settings_from_args(_parser().parse_args(list(argv)))


def _fatal(*argv: str) -> str:
    with pytest.raises(Fatal) as info:
        _settings(*argv)
    return str(info.value)


def test_defaults() -> None:
    s = _settings()
    assert s == Settings()
    assert s.rsu_id == "rsu1" and s.map is None
    assert s.zenoh is True and s.zenoh_listen == [] and s.zenoh_connect == []
    assert s.redis_url == "redis://127.0.0.1:6379/0"
    assert (s.http_host, s.http_port) == ("127.0.0.1", 8000)
    assert s.tick_hz == 10.0 and s.tick_period_s == pytest.approx(0.1)
    assert s.solve_budget_ms == pytest.approx(90.0)
    assert s.stale_after_s == 1.0 and s.planner == "apg" and PLANNERS == METHODS
    assert (s.state_stream_maxlen, s.plan_history, s.max_message_bytes) == (10000, 600, 8192)
    assert s.log_interval_s == 1.0


def test_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("APG_TICK_HZ", "20")
    monkeypatch.setenv("APG_ZENOH_LISTEN", "tcp/127.0.0.1:7447,tcp/127.0.0.1:7448")
    monkeypatch.setenv("APG_ZENOH_CONNECT", '["tcp/10.0.0.2:7447", "udp/[::1]:7447"]')
    monkeypatch.setenv("APG_REDIS_URL", "none")
    monkeypatch.setenv("APG_ZENOH", "true")
    s = _settings()
    assert s.tick_hz == 20.0
    assert s.solve_budget_ms == pytest.approx(45.0)  # no budget given: 90 % of the period
    assert s.zenoh_listen == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert s.zenoh_connect == ["tcp/10.0.0.2:7447", "udp/[::1]:7447"]
    assert s.redis_url is None


def test_flags_override_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path
) -> None:
    monkeypatch.setenv("APG_TICK_HZ", "20")
    monkeypatch.setenv("APG_RSU_ID", "from-env")
    monkeypatch.setenv("APG_ZENOH_LISTEN", "tcp/127.0.0.1:7447")
    monkeypatch.setenv("APG_REDIS_URL", "NONE")
    map_json = tmp_path / "map.json"
    map_json.write_text("{}")
    s = _settings(
        "--tick-hz", "5",
        "--rsu-id", "rsu-7",
        "--zenoh-listen", "tcp/0.0.0.0:7450,udp/127.0.0.1:7451",
        "--zenoh-listen", "unixsock-stream/tmp/apg.sock",
        "--redis-url", "rediss://cache.example:6380/1",
        "--no-zenoh",
        "--map", str(map_json),
        "--http-port", "0",
        "--solve-budget-ms", "150",
    )  # fmt: skip
    assert s.tick_hz == 5.0 and s.rsu_id == "rsu-7" and s.http_port == 0
    assert s.zenoh_listen == [
        "tcp/0.0.0.0:7450",
        "udp/127.0.0.1:7451",
        "unixsock-stream/tmp/apg.sock",
    ]
    assert s.redis_url == "rediss://cache.example:6380/1" and s.zenoh is False
    assert s.map == map_json and s.solve_budget_ms == 150.0
    # an empty flag clears a list the environment set
    assert _settings("--zenoh-listen", "").zenoh_listen == []


@pytest.mark.parametrize(
    ("argv", "flag", "words"),
    [
        (["--solve-budget-ms", "100"], "--solve-budget-ms", "below the tick period 100 ms"),
        (["--tick-hz", "20", "--solve-budget-ms", "60"], "--solve-budget-ms", "tick period 50"),
        (["--zenoh-listen", "tcp/127.0.0.1"], "--zenoh-listen", "not a Zenoh endpoint"),
        (["--zenoh-connect", "http/127.0.0.1:7447"], "--zenoh-connect", "not a Zenoh endpoint"),
        (["--zenoh-connect", "tcp/127.0.0.1:70000"], "--zenoh-connect", "port 0-65535"),
        (["--redis-url", "127.0.0.1:6379"], "--redis-url", "must start with redis://"),
        (["--http-port", "65536"], "--http-port", "less than or equal to 65535"),
        (["--http-port", "-1"], "--http-port", "greater than or equal to 0"),
        (["--no-zenoh", "--redis-url", "none"], "--redis-url", "no bus: enable Zenoh"),
        (["--tick-hz", "0"], "--tick-hz", "greater than 0"),
        (["--tick-hz", "60"], "--tick-hz", "less than or equal to 50"),
        (["--rsu-id", "rsu 1"], "--rsu-id", "pattern"),
        (["--planner", "greedy"], "--planner", "'apg'"),
        (["--state-stream-maxlen", "10"], "--state-stream-maxlen", "greater than or equal"),
        (["--map", "/no/such/map.json"], "--map", "no such file"),
    ],
)
def test_bad_values_are_fatal_naming_the_flag(argv: list[str], flag: str, words: str) -> None:
    message = _fatal(*argv)
    line = next(ln for ln in message.splitlines() if flag in ln)
    assert words in line, message


def test_bad_environment_names_the_flag(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("APG_HTTP_PORT", "http")
    monkeypatch.setenv("APG_ZENOH_LISTEN", "[not json")
    message = _fatal()
    assert "--http-port: " in message and "--zenoh-listen: not a JSON list" in message
    assert message.count("\n") == 2  # a header and one line per error


def test_help_lists_every_flag(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for name in Settings.model_fields:
        flag = "--" + name.replace("_", "-")
        assert flag in text, flag
        assert f"APG_{name.upper()}" in " ".join(text.split())  # help lines wrap
    assert "--no-zenoh" in text


def test_unrelated_namespace_attributes_are_ignored() -> None:
    ns = argparse.Namespace(json=True, tick_hz="25")
    s = settings_from_args(ns)
    assert s.tick_hz == 25.0 and s.solve_budget_ms == pytest.approx(36.0)
