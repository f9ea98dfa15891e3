"""Scenario sampling: the paper's batch, denser batches, Poisson flows, demand names."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clients.scenario import Demand, demand, sample_flow, sample_scenario
from solver.geometry import default_map

MAP = default_map()


def lane_gaps_ok(sc) -> bool:
    lanes: dict[tuple[str, int], list[tuple[float, float]]] = {}
    for v in sc.vehicles:
        p = MAP.paths[v.path_index]
        lanes.setdefault((p.entry, p.lane_in), []).append((v.s_m, v.v_mps))
    for cars in lanes.values():
        cars.sort(reverse=True)
        for (s_l, v_l), (s_f, v_f) in itertools.pairwise(cars):
            if s_l - s_f < 6.0 + max(v_f**2 - v_l**2, 0.0) / 6.0 - 1e-9:
                return False
    return True


@pytest.mark.parametrize("n", [8, 12, 16, 24])
def test_dense_batches_keep_safe_gaps_and_their_window(n: int) -> None:
    for seed in range(5):
        sc = sample_scenario(MAP, seed, n, penetration=0.5)
        ahead = [MAP.paths[v.path_index].stop_line_s - v.s_m for v in sc.vehicles]
        window = (30.0, 50.0) if n <= 16 else (30.0, 70.0)
        assert len(sc.vehicles) == n and lane_gaps_ok(sc)
        assert window[0] <= min(ahead) and max(ahead) <= window[1]
        assert sum(v.kind == "cav" for v in sc.vehicles) == round(0.5 * n)


def test_the_paper_batch_is_unchanged_by_the_density_axis() -> None:
    # the default window of 8 vehicles is the paper's: committed cases replay
    assert sample_scenario(MAP, 3, 8) == sample_scenario(MAP, 3, 8, upstream_m=(30.0, 50.0))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), rate=st.sampled_from([300.0, 600.0, 1200.0]))
def test_a_flow_arrives_in_order_at_its_paths_start(seed: int, rate: float) -> None:
    sc = sample_flow(MAP, seed, rate, 60.0, penetration=0.5)
    times = [v.arrive_s for v in sc.vehicles]
    assert times == sorted(times) and all(0.0 < t < 60.0 for t in times)
    assert all(v.s_m == 0.0 and 6.0 <= v.v_mps <= 10.0 for v in sc.vehicles)
    assert [v.vehicle_id for v in sc.vehicles] == [f"v{k}" for k in range(len(times))]


def test_a_flows_count_is_poisson_at_its_rate() -> None:
    # 4 approaches x 600 veh/h x 120 s = 80 expected per case; 200 cases
    counts = np.array([len(sample_flow(MAP, s, 600.0).vehicles) for s in range(200)])
    assert abs(counts.mean() - 80.0) < 3 * np.sqrt(80.0 / 200) + 0.5
    assert 0.6 * 80 < counts.var() < 1.4 * 80  # Poisson: variance = mean


def test_demand_names_read_back() -> None:
    assert demand("8") == Demand() and demand(24).vehicles == 24
    assert demand("600vph") == Demand(flow_vph=600.0)
    assert demand("600VPH/180s") == Demand(flow_vph=600.0, duration_s=180.0)
    for d in (Demand(vehicles=16), Demand(flow_vph=300.0), Demand(flow_vph=900, duration_s=200)):
        assert demand(d.name) == d
    assert Demand(flow_vph=300.0).time_limit_s == 180.0 and Demand().time_limit_s == 40.0
    for bad in ("", "lots", "0", "-5vph", "600vph/xs", "100"):
        with pytest.raises(ValueError, match="demand"):
            demand(bad)
