"""Benchmarks behind `apg bench` (not tests)."""

__all__: list[str] = []
