"""Projected IDM: the projected leader and the free-road equilibrium (what every baseline
keeps is in ``test_baselines.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from clients.scenario import Scenario, ScenarioVehicle
from clients.world import RunResult, drivers_for, run_closed_loop
from solver.baselines.pidm import PIDM_IDM, VIRTUAL_OFFSET_M, PidmPlanner
from solver.geometry import default_map
from solver.planning import VehicleSnapshot
from tests.solver.baselines.helpers import two_cavs_crossing

MAP = default_map()
SN = MAP.route_index("S", "N")
WE = MAP.route_index("W", "E")
ZONE = int(MAP.conflicts.zones_for(SN, WE)[0])  # the one zone S->N and W->E share
CP_SN = float(MAP.conflicts.zone_a_cp[ZONE])
CP_WE = float(MAP.conflicts.zone_b_cp[ZONE])


def crossing(d_sn_m: float, v_sn: float, d_we_m: float, v_we: float) -> RunResult:
    """CAVs on S->N and W->E at the given distances [m] to their shared conflict point."""
    return two_cavs_crossing(PidmPlanner(MAP), CP_SN - d_sn_m, CP_WE - d_we_m, v_sn=v_sn, v_we=v_we)


def test_the_one_nearer_the_conflict_point_leads_and_the_other_keeps_the_gap() -> None:
    """The follower starts 2 m inside the virtual gap's reach and closes at 2 m/s: it
    brakes, and its projected gap never drops below zero while the pair is open."""
    offset = VIRTUAL_OFFSET_M
    res = crossing(45.0 + offset + 2.0, 9.0, 45.0, 7.0)
    assert res.success
    d_sn, d_we = CP_SN - res.s_m[:, 0], CP_WE - res.s_m[:, 1]
    open_ = (res.s_m[:, 0] < MAP.conflicts.zone_a_out[ZONE]) & (
        res.s_m[:, 1] < MAP.conflicts.zone_b_out[ZONE]
    )
    gap = (d_sn - d_we - offset)[open_]
    assert gap[0] == pytest.approx(2.0)
    assert gap.min() >= -0.05
    assert res.a_mps2[1, 0] < 0.0  # the follower brakes at once
    (event,) = res.pet
    assert event.first == 1 and event.pet_s > 0.0  # W->E went through first


def test_an_hdv_nearer_its_conflict_point_is_a_projected_leader() -> None:
    pl = PidmPlanner(MAP)
    alone = pl.plan([VehicleSnapshot("c", "cav", SN, CP_SN - 40.0, 8.0)], 0.0)
    both = pl.plan(
        [
            VehicleSnapshot("c", "cav", SN, CP_SN - 40.0, 8.0),
            VehicleSnapshot("h", "hdv", WE, CP_WE - 30.0, 8.0),
        ],
        0.0,
    )
    assert both.accel[0, 0] < alone.accel[0, 0] - 1.0  # it yields to the human
    np.testing.assert_array_equal(both.accel[1], 0.0)


def test_a_free_vehicle_accelerates_toward_the_desired_speed() -> None:
    idm = PIDM_IDM
    plan = PidmPlanner(MAP).plan([VehicleSnapshot("a", "cav", SN, 10.0, 6.0)], 0.0)
    v = plan.v_mps[0]
    assert np.all(np.diff(v) > 0.0) and v[-1] < idm.v0_mps
    # the first step's mean lies between the IDM's command now and at its end
    assert (
        float(idm.free_accel(np.array(v[0])))
        < plan.accel[0, 0]
        < float(idm.free_accel(np.array(6.0)))
    )
    sc = Scenario(0, (ScenarioVehicle("a", "cav", SN, 10.0, 6.0),))
    res = run_closed_loop(MAP, sc, PidmPlanner(MAP), drivers_for(sc, 0))
    assert res.v_mps.max() <= idm.v0_mps + 1e-9
    assert res.v_mps[-1, 0] == pytest.approx(idm.v0_mps, abs=0.05)
