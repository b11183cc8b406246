"""Lanelet2 -> SUMO conversion: fidelity on real and bundled maps, right of way, routing, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import sumolib
from hypothesis import HealthCheck, example, given, settings

from hctrl_sumo import cli
from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.convert import ConversionReport, convert_map, successor_pairs, unroutable_pairs
from hctrl_sumo.maps.lanelet_map import load_map
from hctrl_sumo.maps.sumo_topology import build_topology
from hctrl_sumo.paths import MAPS_DIR
from map_strategies import TWO_LANE_RING_WITH_BYPASSES, MapSpec, intersections, ramps, roundabouts
from strategies import tally

REAL_MAPS = ["DR_USA_Roundabout_SR.osm", "TC_BGR_Intersection_VA.osm", "DR_USA_Roundabout_FT.osm"]
BUNDLED_MAPS = ["hctrl_intersection.osm", "hctrl_roundabout.osm"]


def _map_path(name: str, request: pytest.FixtureRequest) -> Path:
    if name in BUNDLED_MAPS:
        path = MAPS_DIR / name
        if not path.is_file():
            pytest.skip(f"bundled map {name} is not there yet")
        return path
    return request.getfixturevalue("interaction_dir") / "maps" / name


@pytest.fixture(scope="module", params=REAL_MAPS + BUNDLED_MAPS)
def converted(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    osm = _map_path(request.param, request)
    out = tmp_path_factory.mktemp("net")
    return osm, out, convert_map(osm, out)


def test_report_meets_the_targets(converted) -> None:
    osm, _out, report = converted
    r = report.to_json()
    assert list(r) == [
        "map", "lanelets", "lanelets_mapped", "routing_successors", "successors_connected",
        "max_centerline_deviation_m", "netconvert_ok", "structure_warnings", "seconds", "regulatory_elements",
        "max_stop_line_deviation_m", "problems",
    ]
    lmap = load_map(osm)
    assert r["lanelets"] == len(lmap.lanelet_map.laneletLayer) > 0
    assert r["lanelets_mapped"] == r["lanelets"]
    assert r["routing_successors"] == len(successor_pairs(lmap)) > 0
    assert r["successors_connected"] == r["routing_successors"]
    assert 0.0 <= r["max_centerline_deviation_m"] <= 0.3
    assert r["netconvert_ok"] is True
    assert r["structure_warnings"] == [] and r["problems"] == []
    assert 0.0 < r["seconds"] < 60.0


def test_outputs_plain_xml_net_and_lane_index(converted) -> None:
    osm, out, report = converted
    stem = osm.stem
    for suffix in ("nod.xml", "edg.xml", "con.xml", "net.xml", "lanes.json"):
        assert (out / f"{stem}.{suffix}").is_file()
    assert Path(report.net) == out / f"{stem}.net.xml"
    lanes = json.loads(Path(report.lanes).read_text())
    lmap = load_map(osm)
    assert set(lanes) == {str(ll.id) for ll in lmap.lanelet_map.laneletLayer}
    net = sumolib.net.readNet(report.net, withInternal=True)
    for ids in lanes.values():
        assert ids, "every lanelet has at least one SUMO lane"
        for lane_id in ids:
            assert net.getLane(lane_id) is not None


def test_network_keeps_the_map_frame(converted) -> None:
    """No offset: a point on a lanelet's centreline is, as it is, on that lanelet's SUMO lane."""
    osm, _out, report = converted
    net = sumolib.net.readNet(report.net, withInternal=True)
    assert tuple(net.getLocationOffset()) == (0.0, 0.0)
    lanes = json.loads(Path(report.lanes).read_text())
    for ll in load_map(osm).lanelet_map.laneletLayer:
        centre = np.array([[p.x, p.y] for p in ll.centerline])
        mid = geo.interpolate(centre, geo.arc_lengths(centre), np.array([0.5 * geo.arc_lengths(centre)[-1]]))[0]
        dist = min(
            float(geo.point_segment_distances(mid[None, :], np.asarray(net.getLane(x).getShape())[:, :2])[0])
            for x in lanes[str(ll.id)]
        )
        assert dist <= 0.3, f"lanelet {ll.id}: its midpoint is {dist:.2f} m from its SUMO lanes"


def test_every_entry_reaches_every_exit_lanelet2_allows(converted) -> None:
    osm, _out, report = converted
    lmap = load_map(osm)
    lanes = json.loads(Path(report.lanes).read_text())
    graph = lmap.routing_graph
    layer = lmap.lanelet_map.laneletLayer
    allowed = [
        (a, b)
        for a in layer
        if not graph.previous(a, False)
        for b in layer
        if not graph.following(b, False) and graph.getRoute(a, b) is not None
    ]
    assert allowed, "the map has routes from entries to exits"
    assert unroutable_pairs(lmap, report.net, lanes) == []


def test_default_vehicles_drive_every_route(converted) -> None:
    """SUMO's default car, inserted on each entry edge, drives every allowed route to its exit."""
    osm, out, report = converted
    lmap = load_map(osm)
    lanes = json.loads(Path(report.lanes).read_text())
    net = sumolib.net.readNet(report.net)
    graph, layer = lmap.routing_graph, lmap.lanelet_map.laneletLayer
    lines = ["<routes>"]
    for a in layer:
        for b in layer:
            if graph.previous(a, False) or graph.following(b, False) or graph.getRoute(a, b) is None:
                continue
            src = net.getLane(next(x for x in lanes[str(a.id)] if not x.startswith(":"))).getEdge()
            dst = net.getLane([x for x in lanes[str(b.id)] if not x.startswith(":")][-1]).getEdge()
            path, _ = net.getShortestPath(src, dst, vClass="passenger")
            edges = " ".join(e.getID() for e in path)
            lines.append(f'<vehicle id="{a.id}_{b.id}" depart="0"><route edges="{edges}"/></vehicle>')
    lines.append("</routes>")
    routes = out / "check.rou.xml"
    routes.write_text("\n".join(lines) + "\n")
    tripinfo = out / "tripinfo.xml"
    sumo = Path(sumolib.checkBinary("sumo"))
    proc = subprocess.run(
        [str(sumo), "-n", report.net, "-r", str(routes), "--tripinfo-output", str(tripinfo),
         "--end", "900", "--no-step-log", "--time-to-teleport", "-1"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    arrived = {t.get("id") for t in ET.parse(tripinfo).getroot().iter("tripinfo")}
    assert arrived == {line.split('"')[1] for line in lines[1:-1]}


def test_right_of_way_elements_become_yielding_connections(converted) -> None:
    """Every way that a right_of_way element makes wait is a minor link in the SUMO junction logic (a stop link
    at a stop junction)."""
    osm, _out, report = converted
    lmap = load_map(osm)
    topo = build_topology(lmap)
    states = {
        (c.get("from"), c.get("to")): c.get("state")
        for c in ET.parse(report.net).getroot().iter("connection")
        if not c.get("from").startswith(":")
    }
    has_rules = any(hasattr(r, "rightOfWayLanelets") for r in lmap.lanelet_map.regulatoryElementLayer)
    assert bool(topo.prohibitions) == has_rules
    for _prohibitor, prohibited in topo.prohibitions:
        node = topo.edges[prohibited.from_edge].to_node
        minor = {"priority_stop": "s", "allway_stop": "w"}.get(topo.stops.node_types.get(node, ""), "m")
        assert states[(prohibited.from_edge, prohibited.to_edge)] == minor


def test_roundabout_entries_yield_to_the_circle(interaction_dir: Path, tmp_path: Path) -> None:
    """SR: each right_of_way element makes the entry wait (minor link) where it meets the circle (major)."""
    osm = interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm"
    report = convert_map(osm, tmp_path)
    lanes = json.loads(Path(report.lanes).read_text())
    lmap = load_map(osm)
    state_by_via = {
        c.get("via"): c.get("state")
        for c in ET.parse(report.net).getroot().iter("connection")
        if not c.get("from").startswith(":") and c.get("via")
    }

    def first_internal(ll) -> list[str]:
        while not any(x.startswith(":") for x in lanes[str(ll.id)]):
            (ll,) = lmap.routing_graph.following(ll, False)
        return [x for x in lanes[str(ll.id)] if x.startswith(":")]

    rules = [r for r in lmap.lanelet_map.regulatoryElementLayer if hasattr(r, "rightOfWayLanelets")]
    assert len(rules) == 4
    for reg in rules:
        for ll in reg.yieldLanelets():
            states = {state_by_via[x] for x in first_internal(ll) if x in state_by_via}
            assert states == {"m"}, (reg.id, ll.id)
        for ll in reg.rightOfWayLanelets():
            states = {state_by_via[x] for x in first_internal(ll) if x in state_by_via}
            assert states == {"M"}, (reg.id, ll.id)


def test_tiny_devkit_scenario_converts(interaction_dir: Path, tmp_path: Path, capsys) -> None:
    osm = interaction_dir / "maps" / ".TestScenarioForScripts.osm"
    rc = cli.main(["convert", str(osm), "--out", str(tmp_path / "out"), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    report = json.loads(captured.out)
    assert report["lanelets"] == report["lanelets_mapped"] == 2
    assert report["netconvert_ok"] is True
    net = sumolib.net.readNet(str(tmp_path / "out" / "TestScenarioForScripts.net.xml"))
    # its lanelets say location=city, which lanelet2's rules do not know (they give 0 km/h): the town default
    assert [ln.getSpeed() * 3.6 for e in net.getEdges() for ln in e.getLanes()] == pytest.approx([50.0, 50.0], abs=0.02)


# --- bad input -------------------------------------------------------------------------------------------------

_NODES = "".join(
    f'<node id="{i}" lat="{lat}" lon="{lon}" version="1" visible="true"/>'
    for i, (lat, lon) in enumerate([(0.0, 0.0), (0.0, 0.0005), (0.00003, 0.0), (0.00003, 0.0005)], start=1)
)
_WAYS = (
    '<way id="10" version="1" visible="true"><nd ref="1"/><nd ref="2"/><tag k="type" v="curbstone"/></way>'
    '<way id="11" version="1" visible="true"><nd ref="3"/><nd ref="4"/><tag k="type" v="line_thin"/></way>'
)
_LANELET = (
    '<relation id="20" version="1" visible="true"><member type="way" ref="{left}" role="left"/>'
    '<member type="way" ref="10" role="right"/><tag k="type" v="lanelet"/><tag k="subtype" v="road"/>'
    '<tag k="one_way" v="yes"/><tag k="location" v="urban"/></relation>'
)


def _osm(body: str) -> str:
    return f'<?xml version="1.0"?>\n<osm version="0.6" generator="test">{body}</osm>\n'


def test_synthetic_lanelet_converts(tmp_path: Path) -> None:
    """The hand-made one-lanelet map used below is valid when its boundary is present."""
    osm = tmp_path / "one.osm"
    osm.write_text(_osm(_NODES + _WAYS + _LANELET.format(left=11)))
    report = convert_map(osm, tmp_path / "out")
    assert isinstance(report, ConversionReport)
    assert report.lanelets == report.lanelets_mapped == 1
    assert report.max_centerline_deviation_m <= 0.3


@pytest.mark.parametrize(("location", "kmh"), [("urban", 50.0), ("nonurban", 100.0), ("city", 50.0), ("", 50.0)])
def test_lanes_get_the_speed_limit_of_their_location_or_the_town_default(tmp_path: Path, location, kmh) -> None:
    tag = f'<tag k="location" v="{location}"/>' if location else ""
    osm = tmp_path / "one.osm"
    osm.write_text(_osm(_NODES + _WAYS + _LANELET.format(left=11).replace('<tag k="location" v="urban"/>', tag)))
    convert_map(osm, tmp_path / "out")
    net = sumolib.net.readNet(str(tmp_path / "out" / "one.net.xml"))
    assert [ln.getSpeed() * 3.6 for e in net.getEdges() for ln in e.getLanes()] == pytest.approx([kmh], abs=0.02)


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("missing.osm", None, "not found"),
        ("text.osm", "this is not XML at all\n", "not a readable Lanelet2 OSM file"),
        ("empty.osm", _osm(_NODES + _WAYS), "no lanelets"),
        ("nobound.osm", _osm(_NODES + _WAYS + _LANELET.format(left=99)), "99"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path: Path, capsys, name, content, problem) -> None:
    osm = tmp_path / name
    if content is not None:
        osm.write_text(content)
    out = tmp_path / "out"
    rc = cli.main(["convert", str(osm), "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert str(osm) in lines[0] and problem in lines[0]
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ([name] if content is not None else [])


def test_failed_conversion_leaves_existing_out_untouched(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    bad = tmp_path / "bad.osm"
    bad.write_text(_osm(_NODES + _WAYS))
    proc = subprocess.run(
        [sys.executable, "-m", "hctrl_sumo.cli", "convert", str(bad), "--out", str(out)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "no lanelets" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


# --- geometry helpers ------------------------------------------------------------------------------------------


def test_polygon_distance_and_hull() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    d = geo.polygon_distances(np.array([[1.0, 1.0], [3.0, 1.0], [-1.0, -1.0]]), square)
    assert d == pytest.approx([0.0, 1.0, np.sqrt(2.0)])
    hull = geo.convex_hull(np.vstack((square, [[1.0, 1.0], [1.0, 0.5]])))
    assert geo.polygon_area(hull) == pytest.approx(4.0)
    assert len(hull) == 4


def test_cut_keeps_inner_vertices() -> None:
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    part = geo.cut(line, 0.5, 2.5)
    assert part.tolist() == [[0.5, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.5]]


def test_lanelet_with_zero_length_centreline_is_one_clear_map_error(tmp_path):
    from hctrl_sumo.errors import MapError
    from hctrl_sumo.maps.convert import convert_map

    # Both boundaries collapse to a point each: lanelet2 loads it, its centreline has zero length.
    osm = tmp_path / "point.osm"
    osm.write_text("""<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6">
  <node id="1" lat="0.0" lon="0.0"/><node id="2" lat="0.0" lon="0.0"/>
  <node id="3" lat="0.00003" lon="0.0"/><node id="4" lat="0.00003" lon="0.0"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><tag k="type" v="line_thin"/><tag k="subtype" v="solid"/></way>
  <way id="11"><nd ref="3"/><nd ref="4"/><tag k="type" v="line_thin"/><tag k="subtype" v="solid"/></way>
  <relation id="100"><member type="way" ref="11" role="left"/><member type="way" ref="10" role="right"/>
    <tag k="type" v="lanelet"/><tag k="subtype" v="road"/><tag k="one_way" v="yes"/><tag k="location" v="urban"/>
  </relation>
</osm>
""")
    out = tmp_path / "out"
    try:
        convert_map(osm, out)
    except MapError as exc:
        assert str(osm) in str(exc) and "\n" not in str(exc)
    else:
        pytest.fail("a lanelet without length converted")
    assert not out.exists()


def test_no_road_piece_starts_and_ends_at_one_junction(interaction_dir: Path, tmp_path: Path) -> None:
    """FT: a 1 m ring piece between a merge and a diverge of one junction area is folded into that junction (it
    was a self-looped edge that netconvert dropped, then failed on); every lanelet and successor stays in SUMO."""
    osm = interaction_dir / "maps" / "DR_USA_Roundabout_FT.osm"
    topo = build_topology(load_map(osm))
    assert all(e.from_node != e.to_node for e in topo.edges.values())
    report = convert_map(osm, tmp_path)
    assert report.lanelets_mapped == report.lanelets == 48
    assert report.successors_connected == report.routing_successors > 0
    log = (tmp_path / "DR_USA_Roundabout_FT.netconvert.log").read_text()
    assert "self-looped" not in log and "Error" not in log


# --- a folder of maps ------------------------------------------------------------------------------------------


def test_folder_converts_every_map_and_names_the_failed_ones(tmp_path: Path, capsys) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    for name in BUNDLED_MAPS:
        (maps / name).write_bytes((MAPS_DIR / name).read_bytes())
    (maps / "broken.osm").write_text(_osm(_NODES + _WAYS))  # no lanelets
    (maps / "notes.txt").write_text("not a map")
    out = tmp_path / "out"
    rc = cli.main(["convert", str(maps), "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 2
    assert captured.err.count("\n") == 1 and "broken.osm" in captured.err and "1 map(s) failed" in captured.err
    header, *rows = captured.out.strip().splitlines()
    assert header.split() == ["map", "lanelets", "mapped", "successors", "connected", "deviation", "seconds", "status"]
    by_name = {row.split()[0]: row.split() for row in rows}
    assert sorted(by_name) == sorted(["broken.osm", *BUNDLED_MAPS])
    assert by_name["broken.osm"][7] == "failed:" and "no lanelets" in " ".join(by_name["broken.osm"])
    for name in BUNDLED_MAPS:
        cells = by_name[name]
        assert cells[1] == cells[2] and cells[3] == cells[4] and float(cells[5]) <= 0.3 and cells[7] == "ok"
        assert (out / f"{Path(name).stem}.net.xml").is_file()
    assert not any(p.name.startswith("broken") for p in out.iterdir())

    rc = cli.main(["convert", str(maps), "--out", str(tmp_path / "out2"), "--json"])
    captured = capsys.readouterr()
    objects = [json.loads(line) for line in captured.out.strip().splitlines()]
    assert rc == 2 and [Path(o["map"]).name for o in objects] == sorted(["broken.osm", *BUNDLED_MAPS])
    assert [o["status"] for o in objects] == ["failed", "ok", "ok"] and "no lanelets" in objects[0]["error"]
    assert objects[1]["lanelets_mapped"] == objects[1]["lanelets"] == 20


def test_folder_without_maps_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    rc = cli.main(["convert", str(tmp_path), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 2 and captured.out == "" and captured.err.count("\n") == 1 and "no .osm map" in captured.err
    assert not (tmp_path / "out").exists()


def test_a_conversion_that_misses_a_guarantee_is_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    """A network whose check finds a centreline too far from its lanes is written, reported, and exits 2."""
    from hctrl_sumo.maps import convert as convert_module

    monkeypatch.setattr(convert_module, "MAX_CENTERLINE_DEVIATION_M", 0.0)
    osm = MAPS_DIR / BUNDLED_MAPS[0]
    rc = cli.main(["convert", str(osm), "--out", str(tmp_path), "--json"])
    captured = capsys.readouterr()
    assert rc == 2
    report = json.loads(captured.out)
    assert report["problems"] and "from its SUMO lanes" in report["problems"][0]
    assert captured.err.count("\n") == 1 and str(osm) in captured.err and "from its SUMO lanes" in captured.err


# --- generated maps --------------------------------------------------------------------------------------------

GENERATED = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
#: Found by the generator: netconvert stretched the 1.17 m outer ring lane ending at the exit junction by 5 m onto
#: that junction's outline (a triangle beside the lane's prolongation); the exact figures place the triangle there.
SHORT_PIECE_OF_A_THREE_LANE_RING = MapSpec("roundabout", {
    "front": [11.102358636280615, 10.0, 11.102358636280615, 11.703568593444537],
    "between": [1.1656196223004696, 1.1656196223004696, 17.781313953015065, 1.1656196223004696],
    "ring_lanes": 3, "width": 3.5550888002202057, "yield_entries": True, "bypass": [False, False, False, True],
    "approach": 10.57439142892243,
})
#: Found by the generator: the junction of a bypass that leaves its entry far out spans 80 m, lanes prolonged across
#: it cover its middle, and no outline near the centre left the ring lanes uncut (one was cut by 1.87 m).
LONG_BYPASS_DIVERGE_OF_A_THREE_ARM_RING = MapSpec("roundabout", {
    "front": [12.192223405874472, 10.367028160637041, 11.168303719737569],
    "between": [3.5007821202210447, 20.0, 20.11952416080019], "ring_lanes": 3, "width": 3.256726893611675,
    "yield_entries": True, "bypass": [False, True, False], "approach": 5.670351861899258,
})


#: Found by the generator: one ring lane, a bypass asked for on every arm and a 1.2 m ring piece between two arms.
#: The bypass of the 177-degree gap pushed the legs 1.2 km out, its 1.3-2.4 km roads crossed each other, one of them
#: was a junction piece from end to end, and the ring's node and a far arm's node became one node about 1.2 km
#: across, whose outline netconvert could not be kept from cutting 18.5 m off a lane (a centreline 9.23 m from its
#: SUMO lanes). The generator now leaves out bypasses turning more than MAX_BYPASS_TURN_DEG; this map keeps two.
BYPASSES_ROUND_A_SHORT_RING_PIECE = MapSpec("roundabout", {
    "front": [13.450410672938462, 10.0, 9.270688565778626],
    "between": [1.2260720131260907, 23.948672009152112, 10.521578468263478], "ring_lanes": 1, "width": 3.6,
    "yield_entries": True, "bypass": [True, True, True], "approach": 10.696696375231571,
})


def _converts_completely(spec: MapSpec, test: str) -> None:
    """The generated map converts with every guarantee of the converter (report.problems lists any miss)."""
    with tempfile.TemporaryDirectory() as d, tally("gen-maps", test):
        osm = spec.write(Path(d) / f"{spec.kind}.osm")
        topo = build_topology(load_map(osm))
        assert all(e.from_node != e.to_node for e in topo.edges.values())
        report = convert_map(osm, Path(d) / "out")
        assert report.problems == [], (spec, report.problems)
        assert report.lanelets == report.lanelets_mapped and report.routing_successors > 0
        log = (Path(d) / "out" / f"{spec.kind}.netconvert.log").read_text()
        assert "self-looped" not in log and "not connected" not in log


@pytest.mark.slow
@settings(GENERATED, max_examples=14)
@given(spec=roundabouts())
@example(spec=TWO_LANE_RING_WITH_BYPASSES)
@example(spec=SHORT_PIECE_OF_A_THREE_LANE_RING)
@example(spec=LONG_BYPASS_DIVERGE_OF_A_THREE_ARM_RING)
@example(spec=BYPASSES_ROUND_A_SHORT_RING_PIECE)
def test_generated_roundabouts_convert_completely(spec: MapSpec) -> None:
    _converts_completely(spec, "roundabouts: 1-3 ring lanes, short ring pieces")


@pytest.mark.slow
@settings(GENERATED, max_examples=8)
@given(spec=intersections())
def test_generated_intersections_convert_completely(spec: MapSpec) -> None:
    _converts_completely(spec, "intersections: turns crossing twice")


@pytest.mark.slow
@settings(GENERATED, max_examples=12)
@given(spec=ramps())
def test_generated_ramps_convert_completely(spec: MapSpec) -> None:
    _converts_completely(spec, "ramps: merges and diverges a few metres apart")


def test_netconvert_structure_warnings_are_picked_out() -> None:
    from hctrl_sumo.maps.convert import structure_warnings

    log = "\n".join([
        "Success.",
        "Warning: Ignoring self-looped edge '30020#1' at junction 'j4'",
        "Warning: Found sharp turn with radius 7.72 at the start of edge '30004'.",
        "Warning: Lane '30001+30002_1' is not connected from any incoming edge at junction 'n0'.",
        "Warning: Connection '30004_1->30054_0' is only 0.00m short.",
    ])
    assert structure_warnings(log) == (
        "Warning: Ignoring self-looped edge '30020#1' at junction 'j4'",
        "Warning: Lane '30001+30002_1' is not connected from any incoming edge at junction 'n0'.",
    )
