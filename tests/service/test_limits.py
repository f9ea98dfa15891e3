"""Per-sender rate limits: a vehicle at its own rate is never refused, a flood is held
to the rate, and the buckets stay bounded."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from service.limits import SenderLimits


@given(
    gaps=st.lists(st.floats(0.0, 0.5, allow_nan=False), min_size=1, max_size=400),
    rate=st.floats(1.0, 200.0),
)
def test_no_sender_gets_more_than_its_burst_and_rate(gaps: list[float], rate: float) -> None:
    """Over any arrival times, what is let through in [0, T] is at most the burst plus
    rate x T."""
    limits = SenderLimits(rate)
    t, allowed = 0.0, 0
    for gap in gaps:
        t += gap
        allowed += limits.allow("v", t)
    assert allowed <= limits.burst + rate * t + 1e-9


@given(jitter=st.lists(st.floats(-0.03, 0.03, allow_nan=False), min_size=100, max_size=100))
def test_a_vehicle_at_10_hz_with_jitter_is_never_refused(jitter: list[float]) -> None:
    limits = SenderLimits(50.0)
    assert all(limits.allow("v", 0.1 * k + j) for k, j in enumerate(jitter))


def test_a_flood_is_held_to_the_rate_and_others_are_unaffected() -> None:
    limits = SenderLimits(50.0)
    flood = sum(limits.allow("bad", 1e-4 * k) for k in range(10_000))  # 10,000 in 1 s
    assert flood <= 50 + 50 + 1  # the burst, and a second's refill
    assert limits.allow("good", 0.5)


def test_the_buckets_are_bounded_and_idle_senders_forgotten() -> None:
    limits = SenderLimits(10.0, max_senders=100)
    assert all(limits.allow(f"id{k}", 0.0) for k in range(100))
    assert not limits.allow("one-too-many", 0.0)  # every slot busy: refused
    assert len(limits) == 100
    # a second later every bucket has filled up again: the newcomer takes a slot
    assert limits.allow("one-too-many", 1.0)
    assert len(limits) == 1
