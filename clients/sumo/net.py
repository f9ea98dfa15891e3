"""A SUMO network written from the project's own map, in the RSU's frame.

:func:`write_network` turns an :class:`~solver.geometry.IntersectionMap` into SUMO's
plain XML (nodes, edges, connections) and runs ``netconvert`` on it, so that SUMO's
coordinates are the RSU's local ENU frame (x east, y north, origin at the centre) and
its lanes are the map's paths:

* per leg an inbound edge ``<leg>_in`` from ``approach_length_m`` out to the box edge,
  and an outbound edge ``<leg>_out`` from the box edge to ``exit_length_m`` out; each
  edge's shape is the road's centreline, its lanes spread to the right of it with the
  widths that put each lane's centre at the map's offset;
* one junction ``C`` at the centre whose shape is the junction box, so the edges end
  where the map's paths enter and leave the box;
* one connection per route of the map, from its inbound lane to its outbound lane,
  whose internal lane has the map's own in-box connector as its shape; no other
  connection, and no U-turn.

SUMO counts lanes from the right (index 0 is the outermost), the map from the inside
(lane 0 is the innermost): ``sumo_lane = n_lanes - 1 - map_lane``.  netconvert runs with
normalisation off (``--offset.disable-normalization``), so no offset is added to the
coordinates, and with the junction's shape and the connections' shapes kept as given.

:class:`NetMap` says which SUMO lane is which approach, lane and route: the mapping the
bridge uses, built here for a generated network or read from a user's own .net.xml
with its route table (:func:`load_route_table`; docs/sumo.md).  A route table is JSON::

    {"format": "apg-sumo-routes/1", "net": "site.net.xml", "offset_m": [-412.5, -230.0],
     "routes": {"N-S/0": ["north_in_1", "south_out_1"], ...}}

``net`` is the network (relative to the table), ``offset_m`` what to add to SUMO's
coordinates to get the RSU's frame (SUMO's own ``netOffset``, negated, for a network
converted from a frame centred on the junction), and ``routes`` names, for every
route of the map, the SUMO lanes a vehicle on it drives (``<edge>_<index>``, first to
last; the junction's internal lanes are SUMO's connections between them).
:func:`network_deviation` measures how far the map's paths lie from those lanes: the
RSU plans on its map, so SUMO's vehicles must drive on it.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from solver.geometry import IntersectionMap
from solver.paths import Leg

__all__ = [
    "JUNCTION",
    "ROUTE_TABLE_FORMAT",
    "NetMap",
    "RouteLanes",
    "load_route_table",
    "netconvert_binary",
    "network_deviation",
    "write_network",
]

ROUTE_TABLE_FORMAT = "apg-sumo-routes/1"

JUNCTION = "C"
"""The id of the one junction, at the centre."""

_JUNCTION_TYPES = ("right_before_left", "allway_stop", "priority", "unregulated")


def netconvert_binary() -> str:
    """The ``netconvert`` of the ``eclipse-sumo`` wheel (or the PATH's)."""
    try:
        import sumo  # the eclipse-sumo wheel: its SUMO_HOME holds the binaries

        cand = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
        if cand.exists():
            return str(cand)
    except ImportError:
        pass
    found = shutil.which("netconvert")
    if found is None:
        raise FileNotFoundError(
            "netconvert not found: install the sumo extra (pip install 'apg-rsu[sumo]')"
        )
    return found


@dataclass(frozen=True)
class RouteLanes:
    """Where a map route runs in SUMO: its edges, lanes and the internal lane between."""

    route_index: int
    route_id: str
    from_edge: str
    from_lane: int  # SUMO's index
    to_edge: str
    to_lane: int
    via: tuple[str, ...] = ()  # lanes between the first and the last (a user's network)
    depart_offset_m: float = 0.0  # where on the first lane the map's path starts [m]
    depart_limit_m: float = math.inf  # the first lane's length [m]: no departure beyond

    @property
    def edges(self) -> tuple[str, ...]:
        return (self.from_edge, *(v.rpartition("_")[0] for v in self.via), self.to_edge)

    @property
    def lanes(self) -> tuple[str, ...]:
        """SUMO's lane ids of the route, first to last (internal lanes not included)."""
        return (f"{self.from_edge}_{self.from_lane}", *self.via, f"{self.to_edge}_{self.to_lane}")


@dataclass(frozen=True)
class NetMap:
    """The SUMO network of a map: its file, each route's lanes, and the offset that
    takes SUMO's coordinates to the RSU's frame (``map = sumo + offset``)."""

    net_file: Path
    routes: tuple[RouteLanes, ...]
    offset: tuple[float, float] = (0.0, 0.0)

    def to_map(self, x: float, y: float) -> tuple[float, float]:
        """A SUMO position in the RSU's frame."""
        return x + self.offset[0], y + self.offset[1]

    def route_of(self, from_lane_id: str, to_edge: str) -> RouteLanes | None:
        """The map route entering from SUMO lane ``from_lane_id`` (``<edge>_<index>``)
        towards ``to_edge``, if any."""
        edge, _, idx = from_lane_id.rpartition("_")
        for r in self.routes:
            if r.from_edge == edge and str(r.from_lane) == idx and r.to_edge == to_edge:
                return r
        return None

    def route_index(self, from_edge: str, to_edge: str, from_lane: int | None = None) -> int:
        """The map's route index for a SUMO route (its lane on ``from_edge`` given: that
        lane's route); ``KeyError`` when the map has none."""
        for r in self.routes:
            if (r.from_edge, r.to_edge) == (from_edge, to_edge) and (
                from_lane is None or r.from_lane == from_lane
            ):
                return r.route_index
        raise KeyError(f"no route of the map from {from_edge} to {to_edge}")


def _widths(offsets: tuple[float, ...], where: str) -> list[float]:
    """Lane widths [m], innermost first, that put lane k's centre at ``offsets[k]`` to
    the right of the road's centreline (the innermost lane touching it)."""
    widths: list[float] = []
    left = 0.0
    for k, off in enumerate(offsets):
        w = 2.0 * (off - left)
        if w <= 0.5:
            raise ValueError(f"{where}: lane offsets {offsets} give lane {k} a width of {w:.2f} m")
        widths.append(w)
        left += w
    return widths


def _fmt(points: Any) -> str:
    return " ".join(f"{x:.3f},{y:.3f}" for x, y in np.asarray(points, dtype=float))


def _box_r(leg: Leg, half: float) -> float:
    """How far out along ``leg`` its centreline leaves the box [m]."""
    u = leg.u
    return float(min(half / abs(c) for c in u if abs(c) > 1e-12))


def _connector(imap: IntersectionMap, index: int, step_m: float) -> np.ndarray:
    """Route ``index``'s in-box connector, every ``step_m`` [m] and both ends exact."""
    p = imap.paths[index]
    n = max(math.ceil((p.box_exit_s - p.box_entry_s) / step_m) + 1, 2)
    s = np.linspace(p.box_entry_s, p.box_exit_s, n)
    x, y, _ = p.pose(s)
    return np.column_stack([x, y])


def write_network(
    imap: IntersectionMap,
    out_dir: str | Path,
    *,
    junction_type: str = "right_before_left",
    speed_mps: float = 15.0,
    connector_step_m: float = 0.5,
    netconvert: str | None = None,
) -> NetMap:
    """Write ``<name>.nod.xml``, ``.edg.xml``, ``.con.xml`` and the network
    ``<name>.net.xml`` into ``out_dir``; the network's route table.

    ``junction_type`` is SUMO's rule for its human drivers at the junction
    (``right_before_left``, the rule of an uncontrolled junction, by default);
    ``speed_mps`` the lanes' speed limit; ``connector_step_m`` the spacing of the
    internal lanes' shape points."""
    if junction_type not in _JUNCTION_TYPES:
        raise ValueError(f"junction_type {junction_type!r}: expected one of {_JUNCTION_TYPES}")
    if not imap.legs:
        raise ValueError(f"map {imap.name!r} has no legs: a network needs them")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = imap.name
    half = imap.box_half_m
    nodes = ET.Element("nodes")
    box = [(-half, -half), (half, -half), (half, half), (-half, half)]
    ET.SubElement(nodes, "node", id=JUNCTION, x="0", y="0", type=junction_type,
                  shape=_fmt(box), keepClear="false")  # fmt: skip
    edges = ET.Element("edges")
    n_lanes: dict[str, int] = {}
    for leg in imap.legs:
        u = leg.u
        r0 = _box_r(leg, half)
        far_in, far_out = imap.approach_length_m * u, imap.exit_length_m * u
        ET.SubElement(nodes, "node", id=f"{leg.name}_a", x=f"{far_in[0]:.3f}",
                      y=f"{far_in[1]:.3f}", type="dead_end")  # fmt: skip
        if imap.exit_length_m != imap.approach_length_m:
            ET.SubElement(nodes, "node", id=f"{leg.name}_x", x=f"{far_out[0]:.3f}",
                          y=f"{far_out[1]:.3f}", type="dead_end")  # fmt: skip
        end_out = (
            f"{leg.name}_x" if imap.exit_length_m != imap.approach_length_m else f"{leg.name}_a"
        )
        for kind, offsets, frm, to, shape in (
            ("in", leg.inbound_offsets_m, f"{leg.name}_a", JUNCTION, [far_in, r0 * u]),
            ("out", leg.outbound_offsets_m, JUNCTION, end_out, [r0 * u, far_out]),
        ):
            eid = f"{leg.name}_{kind}"
            widths = _widths(offsets, eid)
            n_lanes[eid] = len(widths)
            edge = ET.SubElement(edges, "edge", id=eid, attrib={"from": frm, "to": to},
                                 numLanes=str(len(widths)), speed=f"{speed_mps:g}",
                                 shape=_fmt(shape), spreadType="right")  # fmt: skip
            for k, w in enumerate(widths):  # map lane k is SUMO lane n - 1 - k
                ET.SubElement(edge, "lane", index=str(len(widths) - 1 - k), width=f"{w:.3f}")
    connections = ET.Element("connections")
    routes: list[RouteLanes] = []
    for p in imap.paths:
        frm, to = f"{p.entry}_in", f"{p.exit}_out"
        rl = RouteLanes(p.index, p.route_id, frm, n_lanes[frm] - 1 - p.lane_in, to,
                        n_lanes[to] - 1 - p.lane_out)  # fmt: skip
        routes.append(rl)
        ET.SubElement(connections, "connection", attrib={"from": frm, "to": to},
                      fromLane=str(rl.from_lane), toLane=str(rl.to_lane),
                      shape=_fmt(_connector(imap, p.index, connector_step_m)))  # fmt: skip
    files = {}
    for kind, root in (("nod", nodes), ("edg", edges), ("con", connections)):
        path = out / f"{name}.{kind}.xml"
        ET.indent(root)
        ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
        files[kind] = path
    net = out / f"{name}.net.xml"
    cmd = [netconvert or netconvert_binary(), "--node-files", str(files["nod"]),
           "--edge-files", str(files["edg"]), "--connection-files", str(files["con"]),
           "--output-file", str(net), "--offset.disable-normalization", "true",
           "--no-turnarounds", "true", "--junctions.join", "false",
           "--default.lanewidth", "5", "--no-warnings", "true"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"netconvert failed ({done.returncode}): {done.stderr[-2000:]}")
    return NetMap(net, tuple(routes))


# -- a user's own network --------------------------------------------------------------


def _polyline_distances(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline [m] (points (n, 2), polyline (m, 2))."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    gap = ap - t[..., None] * ab
    return np.asarray(np.sqrt((gap * gap).sum(-1)).min(axis=1))


def _lane_position(point: np.ndarray, polyline: np.ndarray) -> tuple[float, float]:
    """(arc length along ``polyline`` of the point on it nearest ``point``, distance)."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    seg = np.hypot(*ab.T)
    t = np.clip(((point - a) * ab).sum(1) / np.maximum(seg**2, 1e-12), 0.0, 1.0)
    gap = np.hypot(*(a + t[:, None] * ab - point).T)
    k = int(np.argmin(gap))
    return float(seg[:k].sum() + t[k] * seg[k]), float(gap[k])


def _finite_pair(value: Any) -> bool:
    return (isinstance(value, list) and len(value) == 2
            and all(isinstance(c, (int, float)) and math.isfinite(c) for c in value))  # fmt: skip


def _read_net(net_file: Path) -> Any:
    try:
        import sumolib
    except ImportError as exc:  # pragma: no cover - the sumo extra is a test dependency
        raise RuntimeError("a route table needs sumolib: pip install 'apg-rsu[sumo]'") from exc
    return sumolib.net.readNet(str(net_file), withInternal=True)


def route_shape(net: Any, lanes: tuple[str, ...], where: str = "route") -> np.ndarray:
    """The polyline (SUMO's frame) a vehicle drives along ``lanes``: each lane's shape
    and the internal lanes of SUMO's connection from one to the next.  ``ValueError``
    names a lane SUMO lacks or two lanes it does not connect."""
    found = []
    for lane_id in lanes:
        try:
            found.append(net.getLane(lane_id))
        except (KeyError, ValueError, IndexError):
            raise ValueError(f"{where}: SUMO's network has no lane {lane_id!r}") from None
    shapes: list[Any] = []
    for k, lane in enumerate(found):
        lane_id = lanes[k]
        shapes.append(lane.getShape())
        if k + 1 == len(lanes):
            break
        cons = [c for c in lane.getOutgoing() if c.getToLane().getID() == lanes[k + 1]]
        if not cons:
            raise ValueError(f"{where}: SUMO does not connect {lane_id!r} to {lanes[k + 1]!r}")
        via = cons[0].getViaLaneID()
        while via:
            internal = net.getLane(via)
            shapes.append(internal.getShape())
            nxt = internal.getOutgoing()
            via = nxt[0].getViaLaneID() if nxt else ""
    return np.concatenate([np.asarray(sh, dtype=float)[:, :2] for sh in shapes])


def load_route_table(path: str | Path, imap: IntersectionMap) -> NetMap:
    """The :class:`NetMap` of a user's own SUMO network, from its route table (the
    module's text).  ``ValueError`` says what is wrong: a route of the map the table
    lacks or one the map lacks, a lane SUMO lacks, lanes SUMO does not connect."""
    table = Path(path)
    try:
        doc = json.loads(table.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"route table {table}: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != ROUTE_TABLE_FORMAT:
        raise ValueError(f'route table {table}: expected "format": "{ROUTE_TABLE_FORMAT}"')
    offset = doc.get("offset_m", [0.0, 0.0])
    routes_doc = doc.get("routes")
    if not _finite_pair(offset):
        raise ValueError(f"route table {table}: offset_m must be two finite numbers")
    if not isinstance(doc.get("net"), str) or not isinstance(routes_doc, dict):
        raise ValueError(f'route table {table}: needs "net" (a file) and "routes" (an object)')
    net_file = (table.parent / doc["net"]).resolve()
    if not net_file.is_file():
        raise ValueError(f"route table {table}: no network at {net_file}")
    known = {p.route_id for p in imap.paths}
    missing = sorted(known - set(routes_doc))
    unknown = sorted(set(routes_doc) - known)
    if missing or unknown:
        raise ValueError(f"route table {table}: map {imap.name!r} routes not in it: {missing}; "
                         f"in it but not in the map: {unknown}")  # fmt: skip
    net = _read_net(net_file)
    shift = np.asarray(offset, dtype=float)
    routes: list[RouteLanes] = []
    for p in imap.paths:
        lanes = routes_doc[p.route_id]
        if (not isinstance(lanes, list) or len(lanes) < 2
                or not all(isinstance(x, str) and "_" in x for x in lanes)):  # fmt: skip
            raise ValueError(f"route {p.route_id!r}: expected two or more SUMO lane ids")
        route_shape(net, tuple(lanes), f"route {p.route_id!r}")  # every lane, every link
        first = np.asarray(net.getLane(lanes[0]).getShape(), dtype=float)[:, :2]
        pos, _ = _lane_position(np.asarray(p.xy[0]) - shift, first)
        (fe, _, fi), (te, _, ti) = lanes[0].rpartition("_"), lanes[-1].rpartition("_")
        length = float(net.getLane(lanes[0]).getLength())
        routes.append(RouteLanes(p.index, p.route_id, fe, int(fi), te, int(ti),
                                 via=tuple(lanes[1:-1]), depart_offset_m=pos,
                                 depart_limit_m=length))  # fmt: skip
    return NetMap(net_file, tuple(routes), (float(offset[0]), float(offset[1])))


def network_deviation(imap: IntersectionMap, netmap: NetMap) -> dict[str, float]:
    """Per route of the map, how far [m] its path strays from the SUMO lanes that
    carry it (the largest distance of a point of the path to them, in the RSU's
    frame): the RSU plans on the path, SUMO drives the lanes."""
    net = _read_net(netmap.net_file)
    shift = np.asarray(netmap.offset, dtype=float)
    out: dict[str, float] = {}
    for r in netmap.routes:
        shape = route_shape(net, r.lanes, f"route {r.route_id!r}") + shift
        out[r.route_id] = float(
            _polyline_distances(np.asarray(imap.paths[r.route_index].xy), shape).max()
        )
    return out
