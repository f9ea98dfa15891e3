"""Shared test configuration: deterministic hypothesis in CI, a clean APG_* environment."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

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
