"""``MctsPlanner``: Monte Carlo tree search over passing orders.

Source: K. Kurzer et al. 2022 (the APG paper's ``kurzer2022learning``: "Learning reward
models for cooperative trajectory planning with inverse reinforcement learning and
Monte Carlo tree search", IEEE IV 2022).  That work searches continuous actions for
every agent with a learned reward; the APG paper's comparison — and this baseline, as
issue 6 states it — uses the authors' reduced version: a UCT search over *passing
orders* with 1000 iterations per tick, after which the chosen order's first group
accelerates at +2 m/s^2 and the rest brake at -4 m/s^2 until their turn.

What this version keeps: UCT (a node is a partial order, a child appends one vehicle,
selection by mean normalised score plus ``exploration * sqrt(ln N / n)``), a rollout
that completes the order at random and scores it, the +2 / -4 policy inside the rollout
and as the plan, 1000 iterations per tick by default, and re-planning every tick.

The policy an order stands for: a vehicle's turn comes when every vehicle before it in
the order that it shares a conflict zone with has left that zone (and, in the same
inbound lane, not before its leader's turn); until then it brakes at -4 m/s^2 (down to
standstill, no reversing), from then on it accelerates at +2 m/s^2 up to 10 m/s; the
first group is the vehicles whose turn is now.  The vehicles without a pending conflict
are outside the order and drive free flow.

What it simplifies, and why:

* The "cheap simulation" of a rollout is exact and closed-form: under the +2 / -4
  policy each vehicle's motion is fixed by its turn time, so the time it reaches any
  point is a piecewise quadratic, and a whole order is scored by one pass over its
  positions, vectorised over a batch of rollouts with numpy.  The score is the total
  delay [s] of the commanded vehicles (time to leave their last conflict zone minus the
  free-flow time to it) plus ``collision_penalty_s`` for every pair of vehicles inside
  their shared (widened) zone at the same time — a collision or near miss.
* Rollouts are evaluated in batches of ``batch`` leaves (default 100) selected one
  after the other with a virtual visit on the way down (the usual parallel-MCTS
  device), so one numpy call scores them all; the tree sees a batch's results only
  after the batch.  Under contention the wall time of 1000 iterations can pass the
  100 ms tick, where the service's deadline cuts the search (figures:
  docs/performance.md, "The baselines' search").
* The order returned is the best complete order any rollout scored (the simulation is
  deterministic, so a scored order's value is exact); a node whose subtree has been
  enumerated is not visited again, and the search stops early once every order has
  been scored (two vehicles: two rollouts).
* HDVs cannot be told to brake: they are part of the order (a CAV after an HDV waits
  for it to leave their zone), but every rollout predicts them at constant speed
  whatever their place, so the search learns where they are observed to go.  Their row
  of the plan is that prediction; connected HDVs are commanded like CAVs.
* Costs are normalised for UCT by the smallest and largest cost seen so far in the
  tick; turn times are capped at ``cap_s`` (an HDV standing still would otherwise hold
  a CAV behind it forever).

The search's random generator is seeded from ``seed`` and the tick's set of vehicle ids,
so a run replays exactly.  ``deadline_s`` (monotonic clock) stops the search between
batches (one batch is always scored).
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from solver.baselines import plan_from_accel
from solver.baselines._order import Relations, relations
from solver.geometry import IntersectionMap
from solver.model import Horizon, free_flow_plan
from solver.planning import Plan, VehicleSnapshot, snapshot_ids
from solver.problem import Params

__all__ = ["MctsPlanner", "OrderScorer", "SearchResult"]


@dataclass(frozen=True)
class SearchResult:
    """One tick's search: the chosen ``order`` (ids of the vehicles with a pending
    conflict), its ``cost_s``, the rollouts scored and the turn time [s] of each vehicle
    of the order."""

    order: tuple[str, ...]
    cost_s: float
    rollouts: int
    turn_s: tuple[float, ...]


class OrderScorer:
    """The rollout's closed-form simulation for one tick: scores passing orders under
    the +2 / -4 policy.  ``members`` are the snapshot rows that take part in the order;
    orders are arrays of positions into ``members``."""

    def __init__(
        self,
        rel: Relations,
        s_m: np.ndarray,
        v_mps: np.ndarray,
        members: np.ndarray,
        *,
        go_mps2: float = 2.0,
        brake_mps2: float = 4.0,
        v_max_mps: float = 10.0,
        collision_penalty_s: float = 100.0,
        cap_s: float = 60.0,
    ) -> None:
        idx = np.ix_(members, members)
        self.m = int(members.size)
        self.s0 = np.asarray(s_m, dtype=float)[members]
        self.v0 = np.maximum(np.asarray(v_mps, dtype=float)[members], 0.0)
        self.hdv = rel.hdv[members]
        self._any_hdv = bool(self.hdv.any())
        self.zone = rel.zone[idx]
        # zone stretches, 0 off the zone pairs (a point already passed: no NaN to carry)
        self.z_in = np.where(self.zone, rel.zone_in_m[idx], 0.0)
        self.z_out = np.where(self.zone, rel.zone_out_m[idx], 0.0)
        self.lead = rel.lane_lead[idx]
        self.go, self.brake, self.v_max = go_mps2, brake_mps2, v_max_mps
        self.penalty, self.cap_s = collision_penalty_s, cap_s
        # where a member is through with its conflicts
        self.target_m = np.where(self.zone, self.z_out, -np.inf).max(axis=1, initial=-np.inf)
        self.free_s = self.reach_s(self.target_m, np.zeros(self.m))
        self.pairs = np.argwhere(np.triu(self.zone, 1))
        # leader positions of each member (same lane): an order must place them first
        self.leaders = [frozenset(np.flatnonzero(self.lead[k]).tolist()) for k in range(self.m)]

    def reach_s(
        self, x_m: np.ndarray, turn_s: np.ndarray, who: np.ndarray | None = None
    ) -> np.ndarray:
        """When members ``who`` (default all, the last axis) reach arc length ``x_m`` [m]
        given their turn times [s]; 0 if already past it."""
        k = slice(None) if who is None else who
        s0, v0, hdv = self.s0[k], self.v0[k], self.hdv[k]
        ab, ag, vmax = self.brake, self.go, self.v_max
        t_turn = np.minimum(turn_s, self.cap_s)
        d = x_m - s0
        tb = np.minimum(t_turn, v0 / ab)  # braking lasts until the turn or standstill
        s1 = v0 * tb - 0.5 * ab * tb * tb
        v1 = v0 - ab * tb
        t_brake = (v0 - np.sqrt(np.maximum(v0 * v0 - 2.0 * ab * d, 0.0))) / ab
        a2 = np.where(v1 < vmax, ag, -ag)  # toward the speed limit
        d_a = (vmax * vmax - v1 * v1) / (2.0 * a2)
        rem = d - s1
        t_ramp = (-v1 + np.sqrt(np.maximum(v1 * v1 + 2.0 * a2 * rem, 0.0))) / a2
        t_go = np.where(rem <= d_a, t_ramp, (vmax - v1) / a2 + (rem - d_a) / vmax)
        t = np.where(d <= s1, t_brake, t_turn + t_go)
        if self._any_hdv:  # HDVs hold their speed
            shape = np.broadcast(d, v0).shape
            t_hdv = np.divide(d, np.broadcast_to(v0, shape), out=np.full(shape, np.inf),
                              where=np.broadcast_to(v0 > 0, shape))  # fmt: skip
            t = np.where(hdv, t_hdv, t)
        return np.asarray(np.minimum(np.where(d <= 0.0, 0.0, t), self.cap_s))

    def turn_times(self, orders: np.ndarray) -> np.ndarray:
        """Turn time [s] of every member (B, M) under each order (B, M) of positions."""
        b = orders.shape[0]
        rows = np.arange(b)
        turn = np.zeros((b, self.m))
        placed = np.zeros((b, self.m), dtype=bool)
        for k in range(self.m):
            i = orders[:, k]
            # when each placed vehicle leaves the zone it shares with i
            leave = self.reach_s(self.z_out[:, i].T, turn)
            wait = placed & self.zone[i]
            t_i = np.where(wait, leave, 0.0).max(axis=1)
            t_lead = np.where(placed & self.lead[i], turn, 0.0).max(axis=1)
            turn[rows, i] = np.where(self.hdv[i], 0.0, np.maximum(t_i, t_lead))
            placed[rows, i] = True
        return turn

    def cost(self, orders: np.ndarray) -> np.ndarray:
        """Total delay [s] plus the collision penalty, per order (B,)."""
        orders = np.atleast_2d(np.asarray(orders, dtype=np.intp))
        turn = self.turn_times(orders)
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        every = np.arange(self.m)
        # one call for all the times needed: each member through with its conflicts, and
        # both members of each pair in and out of their zone
        who = np.concatenate([every, i, i, j, j])
        x = np.concatenate([self.target_m, self.z_in[i, j], self.z_out[i, j],
                            self.z_in[j, i], self.z_out[j, i]])  # fmt: skip
        t = self.reach_s(x, turn[:, who], who)
        m, p = self.m, i.size
        delay = np.where(self.hdv, 0.0, t[:, :m] - self.free_s).sum(axis=1)
        i_in, i_out, j_in, j_out = (t[:, m + q * p : m + (q + 1) * p] for q in range(4))
        overlap = (i_in < j_out) & (j_in < i_out)  # both inside their zone at once
        return np.asarray(delay + self.penalty * overlap.sum(axis=1))


@dataclass
class _Node:
    """A partial order: children by the member appended, visit counts (``n`` includes
    rollouts in flight), the sum of the scored costs under it."""

    untried: list[int]
    terminal: bool
    children: dict[int, _Node] = field(default_factory=dict)
    n: int = 0
    n_done: int = 0
    cost_sum: float = 0.0
    exhausted: bool = False


class MctsPlanner:
    """UCT over passing orders; the chosen order drives the +2 / -4 plan."""

    def __init__(
        self,
        imap: IntersectionMap,
        *,
        iterations: int = 1000,
        batch: int = 100,
        exploration: float = math.sqrt(2.0),
        collision_penalty_s: float = 100.0,
        seed: int = 0,
        horizon: Horizon | None = None,
        params: Params | None = None,
    ) -> None:
        if iterations < 1 or batch < 1:
            raise ValueError("iterations and batch must be positive")
        self.map = imap
        self.iterations = iterations
        self.batch = batch
        self.exploration = exploration
        self.collision_penalty_s = collision_penalty_s
        self.seed = seed
        self.horizon = horizon or Horizon()
        self.params = params or Params()
        self._tick = 0
        self.last_search: SearchResult | None = None

    def reset(self) -> None:
        self._tick = 0
        self.last_search = None

    def scorer(self, vehicles: Sequence[VehicleSnapshot]) -> tuple[OrderScorer, np.ndarray]:
        """The tick's rollout scorer and its members (snapshot rows with a pending
        conflict), for the search and for checking it."""
        rel = relations(self.map, vehicles)
        members = np.flatnonzero(rel.zone.any(axis=1))
        s = np.array([v.s_m for v in vehicles], dtype=float)
        v = np.array([v.v_mps for v in vehicles], dtype=float)
        prm = self.params
        sc = OrderScorer(
            rel,
            s,
            v,
            members,
            go_mps2=prm.a_max_mps2,
            brake_mps2=-prm.a_min_mps2,
            v_max_mps=prm.v_max_mps,
            collision_penalty_s=self.collision_penalty_s,
        )
        return sc, members

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        t0 = time.perf_counter()
        ids = snapshot_ids(vehicles)
        h, prm = self.horizon, self.params
        v0 = np.array([max(v.v_mps, 0.0) for v in vehicles], dtype=float)
        accel = (
            free_flow_plan(v0, h, prm.a_max_mps2, prm.v_max_mps) if ids else np.zeros((0, h.steps))
        )
        sc, members = self.scorer(vehicles)
        if members.size:
            rng = np.random.default_rng([self.seed, zlib.crc32("\x00".join(sorted(ids)).encode())])
            order, cost, rollouts = self._search(sc, rng, deadline_s)
            turn = sc.turn_times(order[None])[0]
            accel[members] = self._profile(sc, turn)
            self.last_search = SearchResult(
                order=tuple(ids[members[k]] for k in order),
                cost_s=cost,
                rollouts=rollouts,
                turn_s=tuple(float(turn[k]) for k in order),
            )
        else:
            self.last_search = SearchResult((), 0.0, 0, ())
        hdv = np.array([v.kind == "hdv" for v in vehicles], dtype=bool)
        accel[hdv] = 0.0  # the constant-speed prediction
        self._tick += 1
        return plan_from_accel(self.map, vehicles, t_s, accel, method="mcts", tick=self._tick,
                               started_s=t0, horizon=h, params=prm)  # fmt: skip

    # -- the search ---------------------------------------------------------------------
    def _search(
        self, sc: OrderScorer, rng: np.random.Generator, deadline_s: float | None
    ) -> tuple[np.ndarray, float, int]:
        """UCT with batched rollouts; returns (best order, its cost, rollouts scored)."""
        m = sc.m
        root = self._node(sc, [], rng)
        best_order = np.arange(m)
        best_cost = math.inf
        c_lo, c_hi = math.inf, -math.inf
        done = 0
        while done < self.iterations and not (done and root.exhausted):
            if done and deadline_s is not None and time.monotonic() >= deadline_s:
                break
            paths: list[list[_Node]] = []
            prefixes: list[list[int]] = []
            for _ in range(min(self.batch, self.iterations - done)):
                if root.exhausted and (done or paths):
                    break
                path, prefix = self._select(root, sc, rng, c_lo, c_hi)
                paths.append(path)
                prefixes.append(prefix)
            if not paths:
                break
            orders = self._complete(sc, prefixes, rng)
            costs = sc.cost(orders)
            for path, cost in zip(paths, costs.tolist(), strict=True):
                for node in path:
                    node.n_done += 1
                    node.cost_sum += cost
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best_cost, best_order = float(costs[k]), orders[k].copy()
            c_lo, c_hi = min(c_lo, float(costs.min())), max(c_hi, float(costs.max()))
            done += len(paths)
        return best_order, best_cost, done

    def _node(self, sc: OrderScorer, prefix: list[int], rng: np.random.Generator) -> _Node:
        """A new node: the members that may come next (not placed, lane leaders placed),
        in random order of expansion."""
        placed = set(prefix)
        legal = [k for k in range(sc.m) if k not in placed and sc.leaders[k] <= placed]
        rng.shuffle(legal)
        terminal = len(prefix) >= sc.m - 1  # the last member is forced
        return _Node(untried=[] if terminal else legal, terminal=terminal, exhausted=terminal)

    def _select(
        self, root: _Node, sc: OrderScorer, rng: np.random.Generator, c_lo: float, c_hi: float
    ) -> tuple[list[_Node], list[int]]:
        """Walk down by UCT to a node with an untried child, expand it; every node on
        the way gets a visit now (the virtual visit of a rollout in flight)."""
        node, prefix, path = root, [], [root]
        span = c_hi - c_lo
        explore = self.exploration
        while not node.terminal:
            if node.untried:
                k = node.untried.pop()
                prefix.append(k)
                node.children[k] = node = self._node(sc, prefix, rng)
                path.append(node)
                break
            sqrt_log_n = math.sqrt(math.log(node.n)) if node.n > 1 else 0.0
            best_k, best_u = -1, -math.inf
            for k, c in node.children.items():
                if c.exhausted:
                    continue
                # unscored (in flight) or nothing to compare with yet: optimistic
                q = (c_hi - c.cost_sum / c.n_done) / span if c.n_done and span > 0 else 1.0
                u = q + explore * sqrt_log_n / math.sqrt(c.n)
                if u > best_u:
                    best_k, best_u = k, u
            if best_k < 0:
                break
            prefix.append(best_k)
            node = node.children[best_k]
            path.append(node)
        for p in path:
            p.n += 1
        for p in reversed(path):  # mark enumerated subtrees, bottom up
            if not p.exhausted:
                if p.untried or not all(c.exhausted for c in p.children.values()):
                    break
                p.exhausted = True
        return path, prefix

    def _complete(
        self, sc: OrderScorer, prefixes: list[list[int]], rng: np.random.Generator
    ) -> np.ndarray:
        """Each prefix completed at random (lane leaders before their followers): random
        keys for the free members, prefix members keyed by position, then sorted."""
        b, m = len(prefixes), sc.m
        keys = rng.random((b, m))
        for r, prefix in enumerate(prefixes):
            keys[r, prefix] = np.arange(len(prefix)) - m
        pairs = [(int(l), f) for f in range(m) for l in sc.leaders[f]]
        for _ in range(len(pairs)):
            moved = False
            for l, f in pairs:
                bad = keys[:, f] < keys[:, l]
                if bad.any():
                    keys[bad, f], keys[bad, l] = keys[bad, l], keys[bad, f]
                    moved = True
            if not moved:
                break
        return np.argsort(keys, axis=1)

    # -- the plan -----------------------------------------------------------------------
    def _profile(self, sc: OrderScorer, turn: np.ndarray) -> np.ndarray:
        """Per-step accelerations (M, T) of the +2 / -4 policy from the turn times: the
        exact speed change over each plan step."""
        h = self.horizon
        tau = np.concatenate([[0.0], h.tau_end])[None, :]  # (1, T + 1)
        v0, t_turn = sc.v0[:, None], turn[:, None]
        v_stop = np.maximum(v0 - sc.brake * np.minimum(tau, t_turn), 0.0)
        v1 = np.maximum(v0 - sc.brake * t_turn, 0.0)
        ramp = v1 + sc.go * (tau - t_turn)
        ramp = np.where(
            v1 < sc.v_max,
            np.minimum(ramp, sc.v_max),
            np.maximum(v1 - sc.go * (tau - t_turn), sc.v_max),
        )
        v = np.where(tau <= t_turn, v_stop, ramp)
        return np.diff(v, axis=1) / h.dt_s
