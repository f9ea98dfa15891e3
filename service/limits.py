"""Per-sender rate limits: a token bucket per vehicle id.

A vehicle reports at 10 Hz; a sender far above that is either broken or flooding, and
every state it sends costs the RSU a decode, a plausibility check and a map match.  Each
id gets a bucket of ``burst`` tokens refilled at ``rate_hz``; a state takes one, and one
that finds the bucket empty is refused (``rate_limited``).  The buckets are bounded:
at most ``max_senders`` ids at once; a full bucket (a sender idle for ``burst / rate_hz``
seconds) carries no information and is forgotten by :meth:`SenderLimits.prune`, and
while every slot holds a sender that is still busy, a new id is refused too.
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["SenderLimits"]


class SenderLimits:
    """Token buckets by sender id (see the module docstring)."""

    def __init__(
        self,
        rate_hz: float,
        *,
        burst: float | None = None,
        max_senders: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if rate_hz <= 0.0 or max_senders < 1:
            raise ValueError("rate_hz must be > 0 and max_senders >= 1")
        self.rate_hz = rate_hz
        self.burst = max(10.0, rate_hz) if burst is None else burst
        self.max_senders = max_senders
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # id -> (tokens, when)

    def __len__(self) -> int:
        return len(self._buckets)

    def allow(self, sender: str, now_s: float | None = None) -> bool:
        """Take a token of ``sender``'s bucket; False when there is none (or no slot)."""
        now = self.clock() if now_s is None else now_s
        held = self._buckets.get(sender)
        if held is None:
            if len(self._buckets) >= self.max_senders:
                self.prune(now)
                if len(self._buckets) >= self.max_senders:
                    return False
            tokens = self.burst
        else:
            tokens, when = held
            tokens = min(self.burst, tokens + (now - when) * self.rate_hz)
        if tokens < 1.0:
            self._buckets[sender] = (tokens, now)
            return False
        self._buckets[sender] = (tokens - 1.0, now)
        return True

    def prune(self, now_s: float | None = None) -> int:
        """Forget the senders whose bucket has filled up again; how many."""
        now = self.clock() if now_s is None else now_s
        full = [k for k, (tokens, when) in self._buckets.items()
                if tokens + (now - when) * self.rate_hz >= self.burst]  # fmt: skip
        for k in full:
            del self._buckets[k]
        return len(full)
