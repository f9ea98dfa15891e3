"""Fixtures of the apg tests: a real Redis (tests.net)."""

from tests.net import redis_url

__all__ = ["redis_url"]
