"""SUMO demand from the project's scenarios: vehicle types and one vehicle per scenario
vehicle, departing where and as fast as the scenario puts it.

Three vehicle types, all SUMO's Krauss car-following model with its junction model:

* ``hdv``: a human driver as SUMO models one (``sigma`` driver imperfection 0.5, the
  default; it yields at the junction by its rule);
* ``chdv``: the same human with an on-board unit (the bridge gives it the advisory with
  a fixed compliance);
* ``cav``: ``sigma`` 0 (an automated vehicle has no imperfection); the bridge drives it
  on the RSU's advisories with a speed mode that ignores the junction's right of way
  (the RSU decides) but not physics.

Each has the map's vehicle length and width; ``accel``/``decel`` are the bounds the
planner uses for CAVs (``solver.model``) so that SUMO can do what the RSU asks.  A
scenario vehicle whose centre is at arc length ``s`` on its path departs at
``departPos = s + length / 2`` on its inbound edge (which starts where the path does;
SUMO places a vehicle by its front bumper, the project by its centre; on a user's own
network, where the first lane starts elsewhere, plus where on it the path starts) with
``departSpeed = v``, in the lane of its route, all at time 0 (``arrive_s`` later for a
flow's vehicles).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from clients.scenario import Scenario
from clients.sumo.net import NetMap
from solver.geometry import IntersectionMap

__all__ = ["DEFAULT_TYPES", "write_routes"]

DEFAULT_TYPES: dict[str, dict[str, str]] = {
    "hdv": {"carFollowModel": "Krauss", "sigma": "0.5", "tau": "1.0", "accel": "2.6",
            "decel": "4.5", "emergencyDecel": "9.0", "color": "0.6,0.6,0.6"},
    "chdv": {"carFollowModel": "Krauss", "sigma": "0.5", "tau": "1.0", "accel": "2.6",
             "decel": "4.5", "emergencyDecel": "9.0", "color": "0.9,0.6,0.1"},
    "cav": {"carFollowModel": "Krauss", "sigma": "0", "tau": "1.0", "accel": "3.0",
            "decel": "6.0", "emergencyDecel": "9.0", "color": "0.1,0.4,0.9"},
}  # fmt: skip
"""SUMO's parameters per kind (SUMO's defaults for a passenger car where not said)."""


def write_routes(
    imap: IntersectionMap,
    netmap: NetMap,
    scenario: Scenario,
    path: str | Path,
    *,
    types: Mapping[str, Mapping[str, str]] = DEFAULT_TYPES,
) -> Path:
    """Write the scenario as a SUMO route file at ``path``; the path."""
    root = ET.Element("routes")
    for kind in ("hdv", "chdv", "cav"):
        attrs: dict[str, Any] = {"id": kind, "length": f"{imap.vehicle_length_m:g}",
                                 "width": f"{imap.vehicle_width_m:g}", "minGap": "2.0",
                                 "maxSpeed": "20", **types[kind]}  # fmt: skip
        vtype = ET.SubElement(root, "vType", attrib=attrs)
        ET.SubElement(vtype, "param", key="has.ssm.device", value="true")
    by_route = {r.route_index: r for r in netmap.routes}
    half = 0.5 * imap.vehicle_length_m
    for v in sorted(scenario.vehicles, key=lambda v: (v.arrive_s, v.vehicle_id)):
        r = by_route[v.path_index]
        pos = r.depart_offset_m + v.s_m + half
        if pos > r.depart_limit_m:
            raise ValueError(f"{v.vehicle_id}: departs {pos:.1f} m along SUMO lane "
                             f"{r.lanes[0]}, which is {r.depart_limit_m:.1f} m long")  # fmt: skip
        veh = ET.SubElement(root, "vehicle", id=v.vehicle_id, type=v.kind,
                            depart=f"{v.arrive_s:.2f}", departPos=f"{pos:.3f}",
                            departSpeed=f"{v.v_mps:.3f}", departLane=str(r.from_lane),
                            arrivalPos="max")  # fmt: skip
        ET.SubElement(veh, "route", edges=" ".join(r.edges))
    ET.indent(root)
    out = Path(path)
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)
    return out
