"""The WebSocket hub: a sink like the buses, filtered by vehicle, a bounded queue per
client, a slow client dropped and counted without holding up the others."""

from __future__ import annotations

import asyncio

from service.hub import WebSocketHub
from service.metrics import Metrics


def test_clients_get_the_plans_or_their_vehicles_advisories() -> None:
    async def main() -> None:
        hub = WebSocketHub(Metrics(), queue_max=4)
        plans, mine, other = hub.subscribe(), hub.subscribe("a"), hub.subscribe("b")
        assert hub.metrics.ws_clients == 3
        await hub.publish_advisory("a", b'{"vehicle_id": "a"}')
        await hub.publish_advisory("c", b'{"vehicle_id": "c"}')  # nobody listens
        await hub.publish_plan(b'{"tick": 1}')
        assert mine.queue.get_nowait() == '{"vehicle_id": "a"}' and mine.queue.empty()
        assert plans.queue.get_nowait() == '{"tick": 1}' and plans.queue.empty()
        assert other.queue.empty()
        for sub in (plans, mine, other, mine):  # twice: idempotent
            hub.unsubscribe(sub)
        assert hub.metrics.ws_clients == 0

    asyncio.run(main())


def test_a_client_that_falls_behind_is_dropped_and_counted() -> None:
    async def main() -> None:
        metrics = Metrics()
        hub = WebSocketHub(metrics, queue_max=2)
        slow, fast = hub.subscribe(), hub.subscribe()
        for tick in range(3):
            await hub.publish_plan(b"%d" % tick)
            fast.queue.get_nowait()  # this one keeps up
        assert slow.dropped.is_set() and not fast.dropped.is_set()
        assert (metrics.ws_dropped, metrics.ws_clients) == (1, 1)
        await hub.publish_plan(b"3")  # the dropped one is fed no more
        assert slow.queue.qsize() == 2 and fast.queue.get_nowait() == "3"

    asyncio.run(main())
