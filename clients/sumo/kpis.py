"""The run's figures as SUMO itself reports them: tripinfo and the SSM device.

Nothing here is recomputed from trajectories: ``timeLoss`` (the time lost against
driving the whole trip at the speed limit), ``waitingTime`` (time below 0.1 m/s) and
``duration`` per vehicle come from ``--tripinfo-output``; the surrogate safety
measures per conflict (minimum time to collision, minimum post-encroachment time,
maximum deceleration rate to avoid a crash) from ``--device.ssm.file``.  A value
SUMO writes as ``NA`` is left out.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Ssm", "Trip", "read_ssm", "read_tripinfo"]


@dataclass(frozen=True)
class Trip:
    vehicle_id: str
    kind: str
    duration_s: float
    time_loss_s: float
    waiting_s: float


@dataclass
class Ssm:
    """The extremes over every conflict SUMO's SSM device logged."""

    conflicts: int = 0
    min_ttc_s: float | None = None
    min_pet_s: float | None = None
    max_drac_mps2: float | None = None
    pets: list[float] = field(default_factory=list)


def read_tripinfo(path: str | Path) -> list[Trip]:
    out = []
    for el in ET.parse(path).getroot().iter("tripinfo"):
        out.append(Trip(el.get("id", ""), el.get("vType", ""), float(el.get("duration", "nan")),
                        float(el.get("timeLoss", "nan")),
                        float(el.get("waitingTime", "nan"))))  # fmt: skip
    return out


def _value(el: ET.Element | None) -> float | None:
    if el is None:
        return None
    raw = el.get("value", "NA")
    return None if raw == "NA" else float(raw)


def read_ssm(path: str | Path) -> Ssm:
    ssm = Ssm()
    for c in ET.parse(path).getroot().iter("conflict"):
        ssm.conflicts += 1
        ttc, pet, drac = (_value(c.find(t)) for t in ("minTTC", "PET", "maxDRAC"))
        if ttc is not None:
            ssm.min_ttc_s = ttc if ssm.min_ttc_s is None else min(ssm.min_ttc_s, ttc)
        if pet is not None:
            ssm.pets.append(pet)
            ssm.min_pet_s = pet if ssm.min_pet_s is None else min(ssm.min_pet_s, pet)
        if drac is not None:
            ssm.max_drac_mps2 = drac if ssm.max_drac_mps2 is None else max(ssm.max_drac_mps2, drac)
    return ssm
