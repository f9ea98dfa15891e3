"""The one intelligent driver model (IDM) of the project: every car-following law in it.

Treiber, Hennecke and Helbing (2000), per vehicle behind one leader::

    a  = a_max [1 - (v / v0)^delta] - a_max (s* / s)^2          [m/s^2]
    s* = s0 + v T + v (v - v_lead) / (2 sqrt(a_max b))          [m]

with ``v`` its speed, ``v_lead`` the leader's [m/s] and ``s`` the bumper gap [m].  Shaped
like HighwayEnv's single ``IDMVehicle``: one law, its constants a small frozen dataclass
(:class:`IdmParams`), the desired speed also per call (each vehicle's own target).  Every
function takes numpy arrays of any broadcastable shape, or scalars.

Its users: the human drivers and the CAVs' own cruise control (``clients.drivers``), and
the PIDM and iDFST baselines (``solver.baselines.pidm``, ``.idfst``).  Their three
versions were written apart and differed; the parameters make each compute exactly the
floats it computed before:

* **Exponent.**  4 for the drivers and iDFST, 5 for PIDM (``delta``).
* **Floor of s*.**  The drivers floored the whole desired gap at zero,
  ``max(s0 + v T + ..., 0)`` (a fast-receding leader brings s* below s0); PIDM and iDFST
  only its dynamic part, ``s0 + max(v T + ..., 0)`` (s* >= s0): ``gap_floor="desired"``
  or ``"dynamic"``.  The two also add in different orders, kept: ``(s0 + vT) + term``
  and ``s0 + (vT + term)``.  (HighwayEnv floors neither.)
* **Gap at or below zero.**  The drivers never divided by one: they braked at their
  bound ``a_min`` instead, a rule kept at their call (``min_gap_m=0``: no floor); PIDM read
  a gap as at least 1 cm, iDFST as at least 0.1 m (``min_gap_m``).
* **Algebra.**  The drivers and PIDM subtract the interaction from the free-road term,
  ``a(1 - (v/v0)^delta) - a (s*/s)^2`` (HighwayEnv's); iDFST puts it inside the bracket,
  ``a(1 - (v/v0)^delta - (s*/s)^2``) (``bracket=True``).  Equal in exact arithmetic, and
  in floating point too while ``a_max`` is a power of two (the default 2 m/s^2); not
  otherwise.
* **Several leaders.**  PIDM takes the smallest of its one-leader laws; iDFST feeds the
  largest ``s*/s`` over its leaders into one law.  The callers aggregate: :meth:`follow`
  for the first, :meth:`desired_gap_m` and :meth:`accel` for the second.
* **Bounds.**  None in the law.  The drivers floor the result at ``a_min``; PIDM and
  iDFST clip it to the vehicles' limits and never reverse, iDFST never passes v_max.
* **Negative speed.**  The free-road term reads ``max(v, 0)`` (HighwayEnv's); PIDM
  clamped v in its desired gap too, the drivers and iDFST nowhere.  No float changes:
  the simulated world and PIDM's rollout keep v >= 0, and iDFST's rollout dips below
  zero only by a rounding error (|v| ~ 1e-15 m/s), whose fourth power leaves
  ``1 - (v/v0)^4`` at exactly 1.
* **Desired speed.**  Per call, the drivers' type's top speed, which they floor at
  0.1 m/s themselves (as before); the baselines' fixed 10 m/s.
* **Scalars and arrays.**  numpy's power on arrays (SIMD, SVML on AVX-512 machines),
  including its ``x ** 2`` as ``x * x``, and libm's ``pow`` on scalars differ in the
  last bit for some inputs (how often: docs/solver.md, "One IDM").  A scalar stays a
  scalar through the law (numpy scalars use libm), so the drivers (scalar, one vehicle
  at a time) and the baselines (arrays) each keep their floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np

__all__ = ["IdmParams"]


@dataclass(frozen=True)
class IdmParams:
    """The IDM's constants.  ``gap_floor``, ``min_gap_m`` and ``bracket`` keep the
    variants the callers had (module docstring)."""

    a_max_mps2: float = 2.0  # maximum acceleration a_max [m/s^2]
    b_mps2: float = 2.0  # comfortable deceleration b [m/s^2], positive
    v0_mps: float = 10.0  # desired speed v0 [m/s] (a call may pass its own)
    s0_m: float = 2.0  # standstill gap s0 [m]
    headway_s: float = 1.0  # desired time headway T [s]
    delta: float = 4.0  # acceleration exponent
    min_gap_m: float = 0.1  # [m] a smaller gap reads as this; 0: no floor (gaps kept > 0)
    gap_floor: Literal["dynamic", "desired"] = "dynamic"  # the part of s* floored at 0
    bracket: bool = False  # a(1 - (v/v0)^delta - (s*/s)^2) rather than a(...) - a(s*/s)^2

    def __post_init__(self) -> None:
        for name in ("a_max_mps2", "b_mps2", "v0_mps", "delta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        for name in ("s0_m", "headway_s", "min_gap_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be non-negative")
        if self.gap_floor not in ("dynamic", "desired"):
            raise ValueError("gap_floor must be 'dynamic' or 'desired'")

    @overload
    def free_accel(self, v: float, v0_mps: float | None = None) -> float: ...
    @overload
    def free_accel(self, v: np.ndarray, v0_mps: float | np.ndarray | None = None) -> np.ndarray: ...
    def free_accel(self, v, v0_mps=None):
        """Free-road acceleration ``a_max [1 - (max(v, 0) / v0)^delta]`` [m/s^2] at speed
        ``v`` [m/s], desired speed ``v0_mps`` (default ``self.v0_mps``)."""
        v0 = self.v0_mps if v0_mps is None else v0_mps
        return self.a_max_mps2 * (1.0 - (np.maximum(v, 0.0) / v0) ** self.delta)

    @overload
    def desired_gap_m(self, v: float, v_lead: float) -> float: ...
    @overload
    def desired_gap_m(self, v: np.ndarray, v_lead: float | np.ndarray) -> np.ndarray: ...
    def desired_gap_m(self, v, v_lead):
        """The desired gap s* [m] at speed ``v`` behind a leader at ``v_lead`` [m/s],
        floored at zero as ``gap_floor`` says."""
        two_sqrt_ab = 2.0 * math.sqrt(self.a_max_mps2 * self.b_mps2)
        if self.gap_floor == "desired":
            return np.maximum(self.s0_m + v * self.headway_s + v * (v - v_lead) / two_sqrt_ab, 0.0)
        return self.s0_m + np.maximum(v * self.headway_s + v * (v - v_lead) / two_sqrt_ab, 0.0)

    @overload
    def interaction(self, v: float, v_lead: float, gap_m: float) -> float: ...
    @overload
    def interaction(
        self, v: np.ndarray, v_lead: float | np.ndarray, gap_m: float | np.ndarray
    ) -> np.ndarray: ...
    def interaction(self, v, v_lead, gap_m):
        """``(s* / s)^2``, the gap ``s`` [m] floored at ``min_gap_m``."""
        return (self.desired_gap_m(v, v_lead) / np.maximum(gap_m, self.min_gap_m)) ** 2

    @overload
    def accel(self, v: float, interaction: float = 0.0, v0_mps: float | None = None) -> float: ...
    @overload
    def accel(
        self,
        v: np.ndarray,
        interaction: float | np.ndarray = 0.0,
        v0_mps: float | np.ndarray | None = None,
    ) -> np.ndarray: ...
    def accel(self, v, interaction=0.0, v0_mps=None):
        """The law [m/s^2] at speed ``v`` given the interaction term ``(s*/s)^2`` (0:
        free road), in the form ``bracket`` says."""
        if self.bracket:
            v0 = self.v0_mps if v0_mps is None else v0_mps
            ratio = np.maximum(v, 0.0) / v0
            return self.a_max_mps2 * (1.0 - ratio**self.delta - interaction)
        return self.free_accel(v, v0_mps) - self.a_max_mps2 * interaction

    @overload
    def follow(
        self, v: float, v_lead: float, gap_m: float, v0_mps: float | None = None
    ) -> float: ...
    @overload
    def follow(
        self,
        v: np.ndarray,
        v_lead: float | np.ndarray,
        gap_m: float | np.ndarray,
        v0_mps: float | np.ndarray | None = None,
    ) -> np.ndarray: ...
    def follow(self, v, v_lead, gap_m, v0_mps=None):
        """The law [m/s^2] behind one leader at ``v_lead`` [m/s], ``gap_m`` ahead."""
        return self.accel(v, self.interaction(v, v_lead, gap_m), v0_mps)
