"""Small builders shared by the baseline tests (``test_baselines.py`` and the
``test_baseline_*.py`` of each method), all on the default map."""

from __future__ import annotations

from collections.abc import Sequence

from clients.scenario import Scenario, ScenarioVehicle
from clients.world import RunResult, drivers_for, run_closed_loop
from solver.geometry import default_map
from solver.planning import Plan, Planner, VehicleSnapshot

MAP = default_map()


def snap(vid: str, route: str, s: float, v: float, kind: str = "cav") -> VehicleSnapshot:
    """Vehicle ``vid`` on ``route`` ("S-N": from the south, out to the north) at arc
    length ``s`` [m] and speed ``v`` [m/s]."""
    entry, exit_ = route.split("-")
    return VehicleSnapshot(vid, kind, MAP.route_index(entry, exit_), s, v)


def snapshots(scenario: Scenario, ahead_m: float = 0.0) -> list[VehicleSnapshot]:
    """The scenario's vehicles, each ``ahead_m`` further along its path."""
    return [
        VehicleSnapshot(v.vehicle_id, v.kind, v.path_index, v.s_m + ahead_m, v.v_mps)
        for v in scenario.vehicles
    ]


def two_cavs_crossing(
    planner: Planner, s_sn: float, s_we: float, *, v_sn: float = 8.0, v_we: float = 8.0
) -> RunResult:
    """A closed-loop run under ``planner`` of two CAVs that share one conflict zone: "a"
    on S->N at ``s_sn`` and "b" on W->E at ``s_we`` [m], at ``v_sn`` and ``v_we`` [m/s]."""
    scenario = Scenario(
        seed=0,
        vehicles=(
            ScenarioVehicle("a", "cav", MAP.route_index("S", "N"), s_sn, v_sn),
            ScenarioVehicle("b", "cav", MAP.route_index("W", "E"), s_we, v_we),
        ),
    )
    return run_closed_loop(MAP, scenario, planner, drivers_for(scenario, 0))


class Recorder:
    """The planner under test, keeping every plan it returned in a closed loop."""

    def __init__(self, inner: Planner) -> None:
        self.inner = inner
        self.plans: list[Plan] = []

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        plan = self.inner.plan(vehicles, t_s, deadline_s)
        self.plans.append(plan)
        return plan

    def reset(self) -> None:
        self.inner.reset()
