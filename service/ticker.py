"""The RSU's tick: snapshot, solve off the event loop, one decision, publish.

* **Drift-free**: tick ``k`` is due at ``start + k * period`` on the monotonic clock,
  whatever the previous ones took.  A tick that starts more than a period late is run
  at once and counted (``late_ticks``); the schedule then skips ahead to the next due
  time, and the skipped slots are counted and logged — a tick is never skipped silently.
* **Off the loop**: the planner runs in a worker process of its own (or a thread,
  :mod:`service.worker`), one solve at a time, so the event loop keeps taking states
  and serving the API while it solves.
* **Budget**: the planner is given the tick's deadline (``budget_s`` after the tick's
  start, less a margin for the plan's way back) and stops iterating in time for it
  (:meth:`solver.apg.APGPlanner.plan`).  The margin learns: it is at least
  ``return_margin_s`` (unless given, a fifth of the budget and at least 12 ms, for a
  worker the OS holds back now and then) and at least how late after its deadline a
  recent plan came back, with a quarter more and 3 ms to spare (a decaying maximum),
  so that a planner whose last iteration ran long costs the next ticks some solve time
  rather than an overrun; it never exceeds half the budget.  Why these figures:
  ``docs/performance.md``, "What made 20 Hz hold its budget".
* **One decision**: the plan, or none, becomes advisories through
  :func:`solver.advice.decide`, the simulator's own step.  A solve that has not
  returned within ``budget_s`` is an overrun: the tick sends fallback advisories at
  once (every CAV stops before its next conflict zone unless already committed to it)
  and the late plan is dropped when it lands.  While a solve is still running the next
  tick does not start another one; it sends fallbacks too.  An infeasible plan
  (non-finite numbers, or a zone constraint violated by more than ``max_violation``)
  is treated the same way.
* **One encoding**: each advisory and the plan are encoded once and the same bytes go
  to every sink (the bus, the WebSocket hub); a sink's failure is counted and logged
  and never stops the others.

Every figure goes to the RSU's one :class:`~service.metrics.Metrics`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future

from service import messages as msg
from service.bus import Sink
from service.metrics import KINDS, Metrics
from service.registry import Registry
from service.worker import Solver
from solver.advice import AdviceConfig, Decision, WaitWatch, decide
from solver.geometry import IntersectionMap
from solver.planning import Plan

__all__ = ["Ticker", "plan_message"]

log = logging.getLogger("apg.ticker")

_MARGIN_DECAY = 0.99  # per solve: a spike's margin halves in about 70 solves
_MARGIN_SLACK = 1.25  # the margin allows this much more than the lateness seen...
_MARGIN_SLACK_S = 0.003  # ...and this: the same stall again must not overrun
_MARGIN_CAP = 0.5  # of the budget
_MARGIN_FLOOR_S = 0.012  # the least default margin (docs/performance.md)


class Ticker:
    """Runs the planner every ``period_s`` on the registry's snapshot and hands the
    tick's messages to ``bus`` and every one of ``sinks``."""

    def __init__(
        self,
        *,
        rsu_id: str,
        imap: IntersectionMap,
        registry: Registry,
        solver: Solver,
        bus: Sink,
        metrics: Metrics,
        sinks: Sequence[Sink] = (),
        period_s: float = 0.1,
        budget_s: float = 0.08,
        plan_history: int = 600,
        advisory_valid_s: float = 0.5,
        max_violation: float = 0.25,
        mutual_wait_s: float = 3.0,
        return_margin_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        """``budget_s`` [s] is how long a tick waits for its plan; ``advisory_valid_s``
        [s] how long an advisory stays valid; ``max_violation`` the largest residual a
        plan may carry and be sent; ``mutual_wait_s`` [s] how long a CAV may crawl in a
        mutual wait before it is let go (0: never); ``return_margin_s`` [s] the least
        deadline margin."""
        self.rsu_id = rsu_id
        self.imap = imap
        self.registry = registry
        self.solver = solver
        self.sinks: tuple[Sink, ...] = (bus, *sinks)
        self.metrics = metrics
        self.period_s = period_s
        self.budget_s = budget_s
        self.advisory_valid_s = advisory_valid_s
        wait_s = mutual_wait_s if mutual_wait_s > 0 else math.inf
        self.advice = AdviceConfig(max_violation=max_violation, wait_s=wait_s)
        # who has crawled how long: the mutual-wait test's memory between ticks
        self.watch = WaitWatch(self.advice)
        if return_margin_s is None:
            return_margin_s = min(max(0.2 * budget_s, _MARGIN_FLOOR_S), _MARGIN_CAP * budget_s)
        self.return_margin_s = return_margin_s
        self.margin_s = self.return_margin_s  # the learnt one (see the module's text)
        metrics.deadline_margin_s = self.margin_s
        self.clock = clock
        self.wall = wall
        self.tick_no = 0
        self.current: msg.Plan | None = None
        self.history: deque[msg.Plan] = deque(maxlen=plan_history)
        self._running: Future[Plan] | None = None

    # -- the loop -----------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        """Tick until ``stop`` is set."""
        start = self.clock()
        k = 0
        while not stop.is_set():
            due = start + k * self.period_s
            delay = due - self.clock()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=delay)
                if stop.is_set():
                    break
            elif -delay > self.period_s:
                self.metrics.late_ticks += 1
            try:
                await self.tick()
            except Exception:  # one bad tick must not stop the loop
                log.exception("tick %d failed", self.tick_no)
            k += 1
            behind = math.floor((self.clock() - start) / self.period_s) - k
            if behind > 0:  # slots whose time has passed: say so, then catch up
                self.metrics.skipped_slots += behind
                log.warning("tick %d: %d slot(s) of %.0f ms passed while it ran",
                            self.tick_no, behind, 1e3 * self.period_s)  # fmt: skip
                k += behind

    async def tick(self) -> msg.Plan:
        """One tick: snapshot, solve within the budget (or fall back), publish."""
        t0 = self.clock()
        now_wall = self.wall()
        snap = self.registry.snapshot(t0)
        self.tick_no += 1
        m = self.metrics
        plan: Plan | None = None
        cause = ""
        if not snap:
            pass
        elif self._running is not None and not self._running.done():
            cause = "busy"  # the previous solve still runs
        else:
            # the planner stops in time for its plan to come back inside the budget
            deadline = t0 + self.budget_s - self.margin_s
            self._running = self.solver.submit(snap, t0, deadline)
            self._running.add_done_callback(self._landed(deadline))
            try:
                plan = await asyncio.wait_for(
                    asyncio.shield(asyncio.wrap_future(self._running)), timeout=self.budget_s
                )
                m.observe("trip_ms", 1e3 * (self.clock() - t0 - plan.elapsed_s))
            except TimeoutError:
                cause = "overrun"
                self._running.add_done_callback(self._late_plan(self.tick_no, t0))
            except Exception:
                log.exception("planner failed at tick %d", self.tick_no)
                cause = "error"
        if cause in ("overrun", "busy"):
            m.overruns += 1
        waits = self.watch.waits(t0, snap)
        decision = decide(self.imap, snap, plan, config=self.advice, cause=cause, waits=waits)
        self.watch.record(decision)
        message = plan_message(
            self.rsu_id, self.tick_no, decision, now_wall, valid_s=self.advisory_valid_s
        )
        if plan is not None:
            m.observe("solve_ms", 1e3 * plan.elapsed_s)
        if decision.cause:
            m.fallback(decision.cause)
        await self._publish(message)
        m.ticks += 1
        m.observe("tick_ms", 1e3 * (self.clock() - t0))
        m.vehicles = {kind: sum(v.kind == kind for v in snap) for kind in KINDS}
        return message

    def _landed(self, deadline: float) -> Callable[[Future[Plan]], None]:
        """Learns the margin from how late after its deadline a plan came back."""

        def landed(_: Future[Plan]) -> None:
            late = self.clock() - deadline
            decayed = _MARGIN_DECAY * self.margin_s
            needed = _MARGIN_SLACK * late + _MARGIN_SLACK_S
            cap = _MARGIN_CAP * self.budget_s  # the planner keeps at least half the budget
            self.margin_s = min(max(self.return_margin_s, needed, decayed), cap)
            self.metrics.deadline_margin_s = self.margin_s

        return landed

    def _late_plan(self, tick: int, t0: float) -> Callable[[Future[Plan]], None]:
        """Logs, when an overrun's plan lands, how late it was and what the planner
        itself took: the difference is the way to and from the worker."""

        def landed(fut: Future[Plan]) -> None:
            back_ms = 1e3 * (self.clock() - t0)
            if fut.cancelled() or fut.exception() is not None:
                log.warning("tick %d overran; its solve ended without a plan", tick)
                return
            log.warning("tick %d overran: plan back after %.1f ms, %.1f ms of it in the planner",
                        tick, back_ms, 1e3 * fut.result().elapsed_s)  # fmt: skip

        return landed

    async def _publish(self, message: msg.Plan) -> None:
        """Encode each advisory and the plan once; the same bytes go to every sink."""
        self.current = message
        self.history.append(message)
        advisories = [(a.vehicle_id, msg.encode(a)) for a in message.advisories]
        plan = msg.encode(message)
        for adv in message.advisories:
            self.metrics.advisory(adv.mode)
        for sink in self.sinks:
            for vehicle_id, payload in advisories:
                try:
                    await sink.publish_advisory(vehicle_id, payload)
                except Exception as exc:
                    self.metrics.publish_errors += 1
                    log.warning("advisory for %s not sent on %s: %s", vehicle_id, sink.name, exc)
            try:
                await sink.publish_plan(plan)
            except Exception as exc:
                self.metrics.publish_errors += 1
                log.warning("plan %d not sent on %s: %s", message.tick, sink.name, exc)

    def close(self) -> None:
        self.solver.close()


def plan_message(
    rsu_id: str, tick: int, decision: Decision, now_wall: float, *, valid_s: float
) -> msg.Plan:
    """The tick's ``Plan`` message: the decision's advice, valid for ``valid_s`` [s]
    from ``now_wall`` (UNIX time), and what the plan says of every vehicle when there
    is one."""
    advisories = [
        msg.Advisory(
            rsu_id=rsu_id,
            vehicle_id=a.vehicle_id,
            tick=tick,
            t=now_wall,
            acceleration=a.accel_mps2,
            target_speed=a.target_speed_mps,
            planned_s=list(a.planned_s_m),
            planned_v=list(a.planned_v_mps),
            dt=a.dt_s,
            valid_until=now_wall + valid_s,
            mode=a.mode,
            state_seq=a.state_seq,
        )
        for a in decision.advice
    ]
    plan = decision.plan
    if plan is None:
        return msg.Plan(rsu_id=rsu_id, tick=tick, t=now_wall, solve_ms=0.0, converged=False,
                        objective=0.0, advisories=advisories, phi={}, alpha={}, beta={},
                        hdv_actions={}, mode=decision.mode)  # fmt: skip
    ids = plan.vehicle_ids
    return msg.Plan(
        rsu_id=rsu_id,
        tick=tick,
        t=now_wall,
        solve_ms=1e3 * plan.elapsed_s,
        converged=bool(plan.result.converged),
        objective=float(plan.result.objective),
        advisories=advisories,
        phi={v: float(x) for v, x in zip(ids, plan.phi, strict=True)},
        alpha={v: [float(x) for x in row] for v, row in zip(ids, plan.alpha, strict=True)},
        beta={v: float(x) for v, x in zip(ids, plan.beta, strict=True)},
        hdv_actions={
            v: float(plan.accel[r, 0]) for r, v in enumerate(ids) if plan.kinds[r] == "hdv"
        },
        mode="optimal",
    )
