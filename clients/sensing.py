"""What the RSU of a closed-loop run sees and how its advice travels (docs/simulator.md,
"Sensing and communication").

A :class:`Sensing` profile: position and speed noise on every state the RSU
receives, the states' latency and loss, the advisories' latency and loss, whether a
human's acceleration is estimated from the noisy states (a human has no on-board unit
to report it) and the RSU's real-time deadline per solve.  ``perfect`` is what every
table before the profiles ran: the RSU reads the ground truth, the humans' executed
acceleration included, with no latency, no loss and no deadline.  ``field`` has the
values of a deployment (:data:`SENSING`, each with where it comes from).

:class:`Observer` is the RSU's view of the world under a profile, made as the
daemon's registry makes it (``service/registry.py``): each vehicle's latest state to
arrive, extrapolated to the tick with its speed and acceleration (constant
acceleration, no reversing).  :class:`Channel` carries advisories to the vehicles.
Every random draw comes from the stream ``[seed, 7]`` (states) or ``[seed, 8]``
(advisories), so the vehicles' own noise is the same under every profile.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from solver.planning import VehicleSnapshot

__all__ = ["SENSING", "Channel", "Observer", "Sensing", "sensing"]


@dataclass(frozen=True)
class Sensing:
    """One sensing and communication profile (see the module docstring).  Latencies
    in ticks of 0.1 s; losses are probabilities per message; ``deadline_s`` the wall
    time a solve may take before its plan is dropped for the braking fallback (None:
    none, the planner stops on its iteration cap alone and a trial replays exactly)."""

    name: str
    summary: str = ""
    position_sd_m: float = 0.0
    speed_sd_mps: float = 0.0
    state_latency_ticks: int = 0
    state_loss: float = 0.0
    advisory_latency_ticks: int = 0
    advisory_loss: float = 0.0
    estimate_human_accel: bool = False
    deadline_s: float | None = None
    sources: str = ""

    def __post_init__(self) -> None:
        probabilities = (self.state_loss, self.advisory_loss)
        if min(self.position_sd_m, self.speed_sd_mps) < 0 or not all(
            0.0 <= p < 1.0 for p in probabilities
        ):
            raise ValueError(f"bad sensing profile {self.name}: noise >= 0, losses in [0, 1)")
        if min(self.state_latency_ticks, self.advisory_latency_ticks) < 0:
            raise ValueError(f"bad sensing profile {self.name}: latencies >= 0 ticks")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ValueError(f"bad sensing profile {self.name}: a deadline is > 0 s")

    @property
    def perfect(self) -> bool:
        return self == SENSING["perfect"]


SENSING: dict[str, Sensing] = {
    "perfect": Sensing("perfect", "the ground truth, at once, every time (every earlier table)"),
    "field": Sensing(
        "field",
        "a deployment's: roadside sensing and V2X as measured in the field",
        position_sd_m=0.3,
        speed_sd_mps=0.2,
        state_latency_ticks=1,
        state_loss=0.05,
        advisory_latency_ticks=1,
        advisory_loss=0.05,
        estimate_human_accel=True,
        deadline_s=0.09,
        sources=(
            "Position 0.3 m and speed 0.2 m/s (1 sd): roadside lidar/camera fusion and "
            "RTK-corrected GNSS track vehicles to decimetres (RTK fixes are 2-5 cm, "
            "standard automotive GNSS 1-3 m; a fused roadside track sits between). "
            "Latency one 0.1 s tick each way and 5 % loss per message: DSRC and C-V2X "
            "(PC5) deliver within 20-100 ms end to end and 90-99 % of packets at the "
            "ranges of a junction (3GPP TS 22.185 asks 100 ms for V2X safety "
            "messages). Deadline 90 ms: `apg rsu`'s default solve budget at 10 Hz."
        ),
    ),
}


def sensing(name: str) -> Sensing:
    """A named profile (:data:`SENSING`)."""
    try:
        return SENSING[name]
    except KeyError:
        raise ValueError(f"unknown sensing profile {name!r}: one of {', '.join(SENSING)}") from None


@dataclass
class _Heard:
    s_m: float
    v_mps: float
    a_mps2: float
    tick: int  # when it was measured


@dataclass
class Observer:
    """The RSU's view under ``profile``: call :meth:`measure` every tick with the ground
    truth, then :meth:`snapshot` for what the planner sees."""

    profile: Sensing
    rng: np.random.Generator
    dt_s: float = 0.1
    accel_smoothing: float = 0.5  # weight of the newest finite difference
    _pending: deque[tuple[int, int, _Heard]] = field(default_factory=deque, repr=False)
    _latest: dict[int, _Heard] = field(default_factory=dict, repr=False)
    _estimate: dict[int, tuple[_Heard, float]] = field(default_factory=dict, repr=False)

    def measure(
        self,
        tick: int,
        s: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        kinds: tuple[str, ...],
        present: np.ndarray | None = None,
    ) -> None:
        """This tick's states leave the vehicles (and the roadside sensors), noisy,
        each lost with ``state_loss``; those whose latency is up arrive.  ``present``:
        which vehicles are on the map (default all; the others send nothing)."""
        p = self.profile
        n = s.shape[0]
        noise_s = np.asarray(self.rng.normal(0.0, 1.0, n)) * p.position_sd_m
        noise_v = np.asarray(self.rng.normal(0.0, 1.0, n)) * p.speed_sd_mps
        lost = np.asarray(self.rng.random(n)) < p.state_loss
        for k in range(n):
            if lost[k] or (present is not None and not present[k]):
                continue
            heard = _Heard(float(s[k] + noise_s[k]), max(float(v[k] + noise_v[k]), 0.0),
                           float(a[k]), tick)  # fmt: skip
            self._pending.append((tick + p.state_latency_ticks, k, heard))
        while self._pending and self._pending[0][0] <= tick:
            _, k, heard = self._pending.popleft()
            if p.estimate_human_accel and kinds[k] == "hdv":
                heard.a_mps2 = self._estimated(k, heard)
            if k not in self._latest or heard.tick > self._latest[k].tick:
                self._latest[k] = heard

    def _estimated(self, k: int, heard: _Heard) -> float:
        """A human's acceleration from its last two received speeds, smoothed; 0 until
        two have arrived."""
        before = self._estimate.get(k)
        a = 0.0
        if before is not None and heard.tick > before[0].tick:
            diff = (heard.v_mps - before[0].v_mps) / ((heard.tick - before[0].tick) * self.dt_s)
            a = self.accel_smoothing * diff + (1.0 - self.accel_smoothing) * before[1]
        elif before is not None:
            return before[1]
        self._estimate[k] = (heard, a)
        return a

    def snapshot(
        self,
        tick: int,
        inside: np.ndarray,
        ids: tuple[str, ...],
        kinds: tuple[str, ...],
        path_index: np.ndarray,
    ) -> tuple[np.ndarray, list[VehicleSnapshot]]:
        """The vehicles of ``inside`` (the ground truth's cooperation zone) the RSU has
        heard from, each at its latest state extrapolated to ``tick``."""
        rows, snap = [], []
        for k in inside:
            heard = self._latest.get(int(k))
            if heard is None:
                continue
            age = (tick - heard.tick) * self.dt_s
            s, v = _extrapolate(heard.s_m, heard.v_mps, heard.a_mps2, age)
            rows.append(int(k))
            snap.append(VehicleSnapshot(ids[k], kinds[k], int(path_index[k]), s, v, heard.a_mps2))
        return np.array(rows, dtype=np.intp), snap


def _extrapolate(s: float, v: float, a: float, age_s: float) -> tuple[float, float]:
    """Constant acceleration for ``age_s``, no reversing (the registry's rule)."""
    if age_s <= 0.0 or not math.isfinite(a):
        return s, v
    t = min(age_s, v / -a) if a < 0 else age_s
    return s + v * t + 0.5 * a * t * t, max(v + a * t, 0.0)


@dataclass
class Channel:
    """Advisories on their way: each arrives ``latency_ticks`` after it was sent, or is
    lost with ``loss``."""

    latency_ticks: int
    loss: float
    rng: np.random.Generator
    _queue: deque[tuple[int, int, float]] = field(default_factory=deque, repr=False)

    def send(self, tick: int, advice: dict[int, float]) -> None:
        for k, a in sorted(advice.items()):
            if self.rng.random() >= self.loss:
                self._queue.append((tick + self.latency_ticks, k, a))

    def receive(self, tick: int) -> dict[int, float]:
        """What arrives this tick (the newest per vehicle)."""
        out: dict[int, float] = {}
        while self._queue and self._queue[0][0] <= tick:
            _, k, a = self._queue.popleft()
            out[k] = a
        return out
