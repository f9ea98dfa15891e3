"""Shared test configuration: deterministic hypothesis in CI, a clean APG_* environment."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, settings

from tests.net import SHARED_REDIS_URL, RedisServer, free_port, pings, redis_server_executable

settings.register_profile(
    "ci",
    derandomize=True,
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture(autouse=True)
def _clean_apg_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """No APG_* variable of the caller's shell leaks into a test."""
    for key in list(os.environ):
        if key.startswith("APG_"):
            monkeypatch.delenv(key, raising=False)


@pytest.fixture(scope="session")
def redis_url() -> Iterator[str]:
    """The shared Redis at 127.0.0.1:6379, or a private one started for this module."""
    url = SHARED_REDIS_URL
    if pings(url):
        yield url
        return
    server = RedisServer(redis_server_executable(), free_port())
    server.start()
    try:
        yield server.url
    finally:
        server.stop()
