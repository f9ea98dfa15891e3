"""The SUMO network written from the map (clients/sumo/net.py): SUMO's lanes are the
map's paths, in the RSU's own frame, one connection per route and no other."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from clients.sumo.net import (
    JUNCTION,
    ROUTE_TABLE_FORMAT,
    load_route_table,
    netconvert_binary,
    network_deviation,
    write_network,
)
from solver.geometry import IntersectionMap, default_map, parse_map

sumolib = pytest.importorskip("sumolib", reason="the sumo extra is not installed")


def _distances(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline [m]."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    out = []
    for p in points:
        t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        out.append(float(np.min(np.hypot(*(a + t[:, None] * ab - p).T))))
    return np.asarray(out)


def _route_shape(net: object, r: object) -> np.ndarray:
    """The lanes a SUMO vehicle on route ``r`` drives, joined: its inbound lane, the
    internal lane(s) of its connection, its outbound lane."""
    lane = net.getLane(f"{r.from_edge}_{r.from_lane}")  # type: ignore[attr-defined]
    to_id = f"{r.to_edge}_{r.to_lane}"  # type: ignore[attr-defined]
    (con,) = [c for c in lane.getOutgoing() if c.getToLane().getID() == to_id]
    shapes = [lane.getShape()]
    via = con.getViaLaneID()
    while via:
        internal = net.getLane(via)  # type: ignore[attr-defined]
        shapes.append(internal.getShape())
        nxt = internal.getOutgoing()
        via = nxt[0].getViaLaneID() if nxt else ""
    shapes.append(net.getLane(to_id).getShape())  # type: ignore[attr-defined]
    return np.concatenate([np.asarray(s, dtype=float) for s in shapes])


@pytest.mark.parametrize("which", ["default", "three-leg"])
def test_sumos_lanes_are_the_maps_paths_within_a_tenth_of_a_metre(
    tmp_path: Path, which: str
) -> None:
    imap = default_map() if which == "default" else parse_map(_three_leg())
    netmap = write_network(imap, tmp_path)
    net = sumolib.net.readNet(str(netmap.net_file), withInternal=True)
    # no offset: SUMO's frame is the RSU's
    assert tuple(net.getLocationOffset()) == (0.0, 0.0)
    assert net.getNode(JUNCTION).getCoord()[:2] == (0.0, 0.0)
    assert len(netmap.routes) == len(imap.paths)
    for r in netmap.routes:
        path = imap.paths[r.route_index]
        shape = _route_shape(net, r)
        # both ways: SUMO's points on the path, and the path's points on SUMO's lanes
        assert _distances(shape, path.xy).max() <= 0.1, r.route_id
        assert _distances(path.xy, shape).max() <= 0.1, r.route_id
        assert np.hypot(*(shape[0] - path.xy[0])) <= 0.1  # the same ends
        assert np.hypot(*(shape[-1] - path.xy[-1])) <= 0.1
        lane_width = net.getLane(f"{r.from_edge}_{r.from_lane}").getWidth()
        assert lane_width == pytest.approx(5.0 if which == "default" else 3.5)
    # every connection SUMO has is a route of the map; no U-turn, nothing added
    cons = {(c.getFromLane().getID(), c.getToLane().getID())
            for e in net.getEdges(withInternal=False) for lane in e.getLanes()
            for c in lane.getOutgoing()}  # fmt: skip
    want = {(f"{r.from_edge}_{r.from_lane}", f"{r.to_edge}_{r.to_lane}") for r in netmap.routes}
    assert cons == want
    if which == "default":  # SUMO's lane 1 of two is the map's lane 0, the innermost
        assert netmap.route_index("S_in", "N_out", 1) == imap.route_index("S", "N", 0)


def site_network(imap: IntersectionMap, out: Path) -> dict[str, Any]:
    """A network as a user brings one: the map's, converted again by netconvert with
    its defaults (coordinates normalised: SUMO's origin at a corner, not the centre)
    and every id prefixed; its route table, written as its docs say, beside it."""
    made = write_network(imap, out / "plain")
    plain = {k: next((out / "plain").glob(f"*.{k}.xml")) for k in ("nod", "edg", "con")}
    net = out / "site.net.xml"
    subprocess.run([netconvert_binary(), "--node-files", str(plain["nod"]), "--edge-files",
                    str(plain["edg"]), "--connection-files", str(plain["con"]), "--output-file",
                    str(net), "--prefix", "site7_", "--no-turnarounds", "true",
                    "--junctions.join", "false", "--no-warnings", "true"],
                   check=True, capture_output=True, timeout=120)  # fmt: skip
    ox, oy = sumolib.net.readNet(str(net)).getLocationOffset()
    routes = {r.route_id: [f"site7_{r.from_edge}_{r.from_lane}", f"site7_{r.to_edge}_{r.to_lane}"]
              for r in made.routes}  # fmt: skip
    table = {"format": ROUTE_TABLE_FORMAT, "net": net.name, "offset_m": [-ox, -oy],
             "routes": routes}  # fmt: skip
    (out / "routes.json").write_text(json.dumps(table))
    return table


def test_a_users_own_network_is_read_from_its_route_table(tmp_path: Path) -> None:
    """A network with other ids and SUMO's origin elsewhere: with its table's offset its
    lanes are the map's paths within a tenth of a metre, and each route departs where
    the map's path starts; without the offset the same lanes lie 140 m off, and the
    measure says so. On the generated network the measure agrees with this test's own."""
    imap = default_map()
    table = site_network(imap, tmp_path)
    assert table["offset_m"] == [-100.0, -100.0]  # netconvert moved the origin
    netmap = load_route_table(tmp_path / "routes.json", imap)
    assert netmap.offset == (-100.0, -100.0) and netmap.net_file == tmp_path / "site.net.xml"
    assert {r.route_id for r in netmap.routes} == {p.route_id for p in imap.paths}
    strays = network_deviation(imap, netmap)
    assert max(strays.values()) <= 0.1, strays
    for r in netmap.routes:
        assert r.from_edge.startswith("site7_") and r.lanes[0] == table["routes"][r.route_id][0]
        assert abs(r.depart_offset_m) <= 0.1 and r.depart_limit_m > 50.0
        assert netmap.route_index(r.from_edge, r.to_edge, r.from_lane) == r.route_index
    (tmp_path / "raw.json").write_text(json.dumps({**table, "offset_m": [0, 0]}))
    raw = network_deviation(imap, load_route_table(tmp_path / "raw.json", imap))
    assert min(raw.values()) > 100.0  # the offset is (100, 100): 141 m off
    # the generated network, measured both ways
    made = write_network(imap, tmp_path / "gen")
    net = sumolib.net.readNet(str(made.net_file), withInternal=True)
    ours = network_deviation(imap, made)
    for r in made.routes:
        want = _distances(imap.paths[r.route_index].xy, _route_shape(net, r)).max()
        assert ours[r.route_id] == pytest.approx(want, abs=1e-9) and want <= 0.1


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda t: t["routes"].pop("N-S/0"), "routes not in it: ['N-S/0']"),
        (lambda t: t["routes"].update({"X-Y/9": ["a_0", "b_0"]}), "not in the map: ['X-Y/9']"),
        (lambda t: t["routes"].update({"N-S/0": ["site7_N_in_1", "nowhere_0"]}),
         "no lane 'nowhere_0'"),
        (lambda t: t["routes"].update({"N-S/0": ["site7_N_in_1", "site7_N_out_1"]}),
         "does not connect 'site7_N_in_1' to 'site7_N_out_1'"),
        (lambda t: t["routes"].update({"N-S/0": ["site7_N_in_1"]}), "two or more SUMO lane"),
        (lambda t: t.update({"offset_m": [0, "far"]}), "offset_m must be two finite numbers"),
        (lambda t: t.update({"format": "v0"}), "apg-sumo-routes/1"),
        (lambda t: t.update({"net": "elsewhere.net.xml"}), "no network at"),
    ],
)  # fmt: skip
def test_a_bad_route_table_says_what_is_wrong(tmp_path: Path, change: Any, says: str) -> None:
    imap = default_map()
    table = site_network(imap, tmp_path)
    change(table)
    (tmp_path / "bad.json").write_text(json.dumps(table))
    with pytest.raises(ValueError) as err:
        load_route_table(tmp_path / "bad.json", imap)
    assert says in str(err.value)


def test_a_bad_junction_type_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="junction_type"):
        write_network(default_map(), tmp_path, junction_type="roundabout")


def _three_leg() -> dict[str, object]:
    """A T junction (no north leg), one lane each way, lanes 3.5 m wide."""
    legs = [
        {"name": n, "angle_deg": a, "inbound_offsets_m": [1.75], "outbound_offsets_m": [1.75]}
        for n, a in (("E", 0.0), ("S", 270.0), ("W", 180.0))
    ]
    routes = [{"entry": a, "exit": b, "lane_in": 0, "lane_out": 0}
              for a in "ESW" for b in "ESW" if a != b]  # fmt: skip
    return {"format": "apg-map/1", "name": "tee", "box_half_m": 8.0, "stop_line_m": 12.0,
            "approach_length_m": 80.0, "exit_length_m": 60.0, "cooperation_radius_m": 60.0,
            "vehicle": {"length_m": 4.0, "width_m": 1.8}, "legs": legs,
            "routes": routes}  # fmt: skip
