"""The WebSocket clients as one sink of the tick, beside the buses.

The ticker hands :class:`WebSocketHub` the same encoded advisories and plan it hands
every bus.  A client subscribes to every plan, or to one vehicle's advisories; each has
its own bounded queue, filled without waiting, so that a slow client never stalls the
tick or the other clients: a client whose queue is full, or to whom one send does not
go out in time (:mod:`service.routes.ws`), is dropped (the endpoint then closes it with
code 1013) and counted (``ws_dropped``).
"""

from __future__ import annotations

import asyncio

from service.metrics import Metrics

__all__ = ["DROPPED_CLOSE_CODE", "Subscription", "WebSocketHub"]

DROPPED_CLOSE_CODE = 1013
"""The WebSocket close code ("try again later") of a client that fell behind."""


class Subscription:
    """One client's queue of text messages; ``dropped`` once it fell ``maxsize`` behind."""

    def __init__(self, vehicle_id: str | None, maxsize: int) -> None:
        self.vehicle_id = vehicle_id
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize=maxsize)
        self.dropped = asyncio.Event()


class WebSocketHub:
    """Fans each tick's messages out to the WebSocket clients (see the module docstring)."""

    name = "ws"

    def __init__(self, metrics: Metrics, *, queue_max: int = 32) -> None:
        if queue_max < 1:
            raise ValueError(f"queue_max must be >= 1, got {queue_max}")
        self.metrics = metrics
        self.queue_max = queue_max
        self._plans: set[Subscription] = set()
        self._advisories: dict[str, set[Subscription]] = {}

    def subscribe(self, vehicle_id: str | None = None) -> Subscription:
        """Every plan, or with ``vehicle_id`` that vehicle's advisories only."""
        sub = Subscription(vehicle_id, self.queue_max)
        if vehicle_id is None:
            self._plans.add(sub)
        else:
            self._advisories.setdefault(vehicle_id, set()).add(sub)
        self.metrics.ws_clients += 1
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Stop feeding ``sub`` (idempotent)."""
        if sub.vehicle_id is None:
            found = sub in self._plans
            self._plans.discard(sub)
        else:
            subs = self._advisories.get(sub.vehicle_id, set())
            found = sub in subs
            subs.discard(sub)
            if not subs:
                self._advisories.pop(sub.vehicle_id, None)
        if found:
            self.metrics.ws_clients -= 1

    async def publish_advisory(self, vehicle_id: str, payload: bytes) -> None:
        """Queue one advisory for the clients of ``vehicle_id``."""
        subs = self._advisories.get(vehicle_id)
        if subs:
            self._offer(subs, payload.decode())

    async def publish_plan(self, payload: bytes) -> None:
        """Queue one plan for the clients of every plan."""
        if self._plans:
            self._offer(self._plans, payload.decode())

    def drop(self, sub: Subscription) -> None:
        """Drop ``sub`` for falling behind: counted once, its endpoint closes it."""
        if sub.dropped.is_set():
            return
        sub.dropped.set()
        self.unsubscribe(sub)
        self.metrics.ws_dropped += 1
        self.metrics.note("ws_dropped")

    def _offer(self, subs: set[Subscription], text: str) -> None:
        for sub in list(subs):
            try:
                sub.queue.put_nowait(text)
            except asyncio.QueueFull:
                self.drop(sub)
