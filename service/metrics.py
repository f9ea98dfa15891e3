"""The RSU's Prometheus metrics, in a registry of their own (one per RSU, so that
several RSUs, or several tests, in one process never share counters)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "Metrics"]

_MS_BUCKETS = (1, 2, 5, 10, 20, 30, 50, 75, 100, 150, 250, 500, 1000)


class Metrics:
    """Counters, gauges and histograms of one RSU."""

    def __init__(self) -> None:
        r = self.registry = CollectorRegistry(auto_describe=True)
        self.ticks = Counter("apg_ticks", "Ticks run", registry=r)
        self.tick_ms = Histogram(
            "apg_tick_duration_ms", "Wall time of a tick, snapshot to published [ms]",
            buckets=_MS_BUCKETS, registry=r,
        )  # fmt: skip
        self.solve_ms = Histogram(
            "apg_solve_ms", "Wall time of the planner's solve [ms]", buckets=_MS_BUCKETS,
            registry=r,
        )  # fmt: skip
        self.overruns = Counter(
            "apg_overruns", "Ticks whose solve missed the budget (fallback sent)", registry=r
        )
        self.late_ticks = Counter(
            "apg_late_ticks", "Ticks that started more than a period late", registry=r
        )
        self.fallbacks = Counter(
            "apg_fallback_ticks", "Ticks that sent fallback advisories", ["cause"], registry=r
        )
        self.states = Counter("apg_states_accepted", "Vehicle states accepted", registry=r)
        self.rejects = Counter(
            "apg_rejects", "Messages rejected, by reason", ["reason"], registry=r
        )
        self.advisories = Counter(
            "apg_advisories", "Advisories published, by mode", ["mode"], registry=r
        )
        self.vehicles = Gauge(
            "apg_vehicles", "Vehicles in the current plan, by kind", ["kind"], registry=r
        )
        self.publish_errors = Counter(
            "apg_publish_errors", "Advisories or plans a transport failed to send", registry=r
        )

    def render(self) -> bytes:
        """The text exposition format."""
        return generate_latest(self.registry)
