"""Which advisories a vehicle acts on: the fleet and the OBU refuse one from another
RSU, dated in the future or claiming too long a validity (the probe's forged advisory,
t = 1e12, was obeyed and kept for ever)."""

from __future__ import annotations

import time

from hypothesis import given
from hypothesis import strategies as st

from clients.fleet import Fleet
from clients.obu import Obu
from clients.scenario import sample_scenario
from clients.wire import MAX_ADVISORY_SKEW_S, MAX_ADVISORY_VALID_S, advisory_problem
from service import messages as msg
from service.bus.memory import MemoryHub, MemoryLink
from solver.geometry import default_map

MAP = default_map()


def advisory(
    vid: str, t: float, valid_s: float = 0.5, rsu: str = "t1", a: float = -1.0
) -> msg.Advisory:
    return msg.Advisory(rsu_id=rsu, vehicle_id=vid, tick=1, t=t, acceleration=a,
                        target_speed=5.0, planned_s=[0.0], planned_v=[5.0], dt=0.1,
                        valid_until=t + valid_s, mode="optimal", state_seq=1)  # fmt: skip


@given(
    ahead=st.floats(-1e6, 1e12, allow_nan=False),
    valid=st.floats(0.0, 1e12, allow_nan=False),
)
def test_an_advisory_is_refused_exactly_when_it_is_future_dated_or_too_long_lived(
    ahead: float, valid: float
) -> None:
    now = 1_700_000_000.0
    why = advisory_problem(advisory("a", now + ahead, valid), now, "t1")
    future, long_lived = ahead > MAX_ADVISORY_SKEW_S, valid > MAX_ADVISORY_VALID_S + 1e-6
    if future or long_lived:
        assert why
    elif valid < MAX_ADVISORY_VALID_S - 1e-6:
        assert why == ""


def test_another_rsus_advisory_is_refused_and_an_unknown_rsu_is_not_checked() -> None:
    now = time.time()
    assert "not 't1'" in advisory_problem(advisory("a", now, rsu="t2"), now, "t1")
    assert advisory_problem(advisory("a", now, rsu="t2"), now, None) == ""


def test_a_forged_advisory_neither_outranks_nor_outlives_the_rsus() -> None:
    """The fleet's CAV takes the RSU's advisory, refuses a forged one dated 1e12 (or
    valid for a day), and the RSU's next advisory still takes effect."""
    sc = sample_scenario(MAP, 0, 4, penetration=1.0)
    fleet = Fleet(MAP, sc, MemoryLink(MemoryHub(), "t1"))
    vid = fleet.world.ids[0]
    now = time.time()
    fleet.on_advisory(msg.encode(advisory(vid, now, a=-1.0)))
    fleet.on_advisory(msg.encode(advisory(vid, 1e12, a=3.0)))
    fleet.on_advisory(msg.encode(advisory(vid, now, valid_s=86_400.0, a=3.0)))
    fleet.on_advisory(msg.encode(advisory(vid, now + 0.1, a=-2.0)))
    assert fleet.counts.rejected == 2 and fleet.counts.received == 2
    assert fleet._advice(now + 0.2) == {0: -2.0}
    assert fleet._advice(now + 1.0) == {}  # the real one expired: the CAV's own fallback


def test_the_obu_refuses_them_too() -> None:
    obu = Obu("a", link=MemoryLink(MemoryHub(), "t1"))
    got: list[msg.Advisory] = []
    now = time.time()
    for adv in (advisory("a", now), advisory("a", 1e12), advisory("a", now, rsu="t9")):
        obu._take(msg.encode(adv), got.append)
    assert [a.rsu_id for a in got] == ["t1"] and obu.rejected == 2
