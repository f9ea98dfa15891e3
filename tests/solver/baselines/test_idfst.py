"""The iDFST baseline: the tree itself — a linear extension in which no two conflicting
vehicles share a rank (what every baseline keeps is in ``test_baselines.py``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from clients.scenario import sample_scenario
from solver.baselines import conflict_view
from solver.baselines.idfst import IdfstPlanner, spanning_tree
from solver.geometry import default_map
from tests.solver.baselines.helpers import snap, snapshots

MAP = default_map()


def test_each_vehicle_hangs_under_the_deepest_conflicting_vehicle_ahead() -> None:
    """a-b conflict, c is free, d conflicts with b and c.  Hanging d under its nearest
    conflict ahead (c, rank 0) would give it b's rank; the deepest (b) does not."""
    edge = np.zeros((4, 4), dtype=bool)
    for i, j in ((0, 1), (1, 3), (2, 3)):
        edge[i, j] = edge[j, i] = True
    parent, rank = spanning_tree(edge)
    assert parent.tolist() == [-1, 0, -1, 1]
    assert rank.tolist() == [0, 1, 0, 2]


@pytest.mark.parametrize("penetration", [0.5, 1.0])
@pytest.mark.parametrize("seed", range(6))
def test_the_order_is_a_linear_extension_with_conflict_free_ranks(
    seed: int, penetration: float
) -> None:
    sc = sample_scenario(MAP, seed, 8, penetration=penetration)
    pl = IdfstPlanner(MAP)
    for ahead in (0.0, 20.0, 40.0):  # approaching, at the stop line, inside the box
        vehicles = snapshots(sc, ahead)
        pl.plan(vehicles, 0.0)
        order = pl.last_order
        assert order is not None and sorted(order.vehicle_ids) == sorted(
            v.vehicle_id for v in vehicles
        )
        for k, p in enumerate(order.parent):
            if p >= 0:
                assert p < k  # the parent passes earlier in the sequence ...
                assert order.rank[k] == order.rank[p] + 1  # ... and a child after it
        # passing by rank (ties in sequence) puts every parent before its children
        by_rank = sorted(range(len(order.rank)), key=lambda k: (order.rank[k], k))
        place = {k: n for n, k in enumerate(by_rank)}
        assert all(place[p] < place[k] for k, p in enumerate(order.parent) if p >= 0)
        rank = dict(zip(order.vehicle_ids, order.rank, strict=True))
        for zp in conflict_view(MAP, vehicles):  # independent of the planner's graph
            a, b = vehicles[zp.i].vehicle_id, vehicles[zp.j].vehicle_id
            assert rank[a] != rank[b], f"{a} and {b} conflict but share rank {rank[a]}"


def test_the_cav_order_is_kept_and_hdvs_are_ranked_where_observed() -> None:
    """Once chosen, the CAVs keep their order even when the one behind draws level; an
    HDV is placed by where it is now."""
    pl = IdfstPlanner(MAP)
    first = [
        snap("a", "S-N", 50.0, 8.0),
        snap("b", "W-E", 45.0, 8.0),
        snap("h", "E-W", 30.0, 8.0, "hdv"),
    ]
    pl.plan(first, 0.0)
    assert pl.last_order is not None
    assert pl.last_order.vehicle_ids == ("a", "b", "h")
    later = [replace(first[0], s_m=60.0), replace(first[1], s_m=62.0), replace(first[2], s_m=65.0)]
    pl.plan(later, 1.0)
    assert pl.last_order.vehicle_ids == ("h", "a", "b")
    assert pl.last_order.rank == (0, 1, 2)
    pl.reset()
    pl.plan(later, 0.0)
    assert pl.last_order.vehicle_ids == ("h", "b", "a")  # a fresh run orders by distance


def test_the_follower_brakes_behind_its_virtual_leader() -> None:
    """Two CAVs level with each other on crossing paths: the first in the order drives
    on, the second falls back to open the virtual gap."""
    pl = IdfstPlanner(MAP)
    plan = pl.plan([snap("a", "S-N", 45.0, 8.0), snap("b", "W-E", 45.0, 8.0)], 0.0)
    assert pl.last_order is not None and pl.last_order.vehicle_ids == ("a", "b")
    assert plan.first_accel[0] > 0.0 and plan.first_accel[1] == -4.0
