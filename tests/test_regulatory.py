"""Regulatory elements in SUMO: all-way stops, STOP signs and stop lines, checked on the written network and by
SUMO's own drivers; every element of a map read, mapped or ignored with the reason."""

from __future__ import annotations

import json
import math
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import sumolib
from hypothesis import HealthCheck, given, settings

from hctrl_sumo import cli
from hctrl_sumo.maps.convert import convert_map
from hctrl_sumo.maps.regulatory import reads_as_stop
from hctrl_sumo.maps.sumo_stops import STOP_LINE_TOLERANCE_M
from map_strategies import MapSpec, intersections

#: SUMO counts a car slower than this as stopped (SUMO_const_haltingSpeed), m/s.
HALTING_SPEED_MS = 0.1
FOUR_ARMS = [k * math.pi / 2.0 for k in range(4)]
ARMS = {(i, j): (0.5, 0.5) for i in range(4) for j in range(4) if i != j}


def _crossing(control: str, stop_back: float, major: tuple[int, int] | None = (0, 2)) -> MapSpec:
    return MapSpec("intersection", {"angles": FOUR_ARMS, "near": 12.0, "width": 3.5, "arms": ARMS, "major": major,
                                    "control": control, "stop_back": stop_back})


def _convert(spec: MapSpec, folder: Path):
    osm = spec.write(folder / "x.osm")
    return osm, convert_map(osm, folder / "out")


def _junction_types(net: Path) -> Counter:
    return Counter(j.get("type") for j in ET.parse(net).getroot().iter("junction") if j.get("type") != "internal")


def _stop_offsets(net: Path) -> dict[str, float]:
    return {
        lane.get("id"): float(lane.find("stopOffset").get("value"))
        for lane in ET.parse(net).getroot().iter("lane") if lane.find("stopOffset") is not None
    }


def _drive(net_path: Path, approach: str, folder: Path) -> list[tuple[str, float, float]]:
    """One SUMO default car from the start of edge ``approach`` to an exit: (lane, position, speed) each 0.1 s."""
    net = sumolib.net.readNet(str(net_path))
    edges = [net.getEdge(approach)]
    while edges[-1].getOutgoing():
        edges.append(sorted(edges[-1].getOutgoing(), key=lambda e: e.getID())[0])
    routes = folder / "one.rou.xml"
    routes.write_text(f'<routes><vehicle id="v" depart="0"><route edges="{" ".join(e.getID() for e in edges)}"/>'
                      "</vehicle></routes>\n")
    fcd = folder / "fcd.xml"
    subprocess.run([sumolib.checkBinary("sumo"), "-n", str(net_path), "-r", str(routes), "--fcd-output", str(fcd),
                    "--step-length", "0.1", "--precision", "4", "--no-step-log"], check=True, capture_output=True, timeout=120)
    return [(v.get("lane"), float(v.get("pos")), float(v.get("speed")))
            for v in ET.parse(fcd).getroot().iter("vehicle")]


def _before_entering(trace: list[tuple[str, float, float]], approach: str) -> list[tuple[str, float, float]]:
    """The trace up to the step before the car first leaves its approach lane."""
    out = []
    for row in trace:
        if not row[0].startswith(f"{approach}_"):
            break
        out.append(row)
    assert len(out) < len(trace), "the car never left its approach"
    return out


@pytest.mark.parametrize(("subtype", "stop"), [
    ("usR1-1", True), ("de206", True), ("206", True), ("stop", True), ("cn_stop", True),
    ("usR1-2", False), ("de205", False), ("bus_stop", False), ("nostop", False), ("de274", False),
])
def test_sign_subtypes_that_read_as_stop(subtype: str, stop: bool) -> None:
    assert reads_as_stop(subtype) is stop


@pytest.mark.parametrize(("control", "junction", "state"), [
    ("all_way_stop", "allway_stop", "w"), ("stop", "priority_stop", "s"), ("yield", "priority", "m"),
])
def test_a_car_alone_stops_before_a_stop_junction_and_not_before_a_yield(tmp_path: Path, control: str,
                                                                        junction: str, state: str) -> None:
    """SUMO's own driver on a minor approach comes to a stop (below SUMO's halting speed) before entering an
    all-way stop or a STOP sign, and keeps above 1 m/s on its way through a yield; the links from that approach have the state the junction type gives."""
    _osm, report = _convert(_crossing(control, 0.0), tmp_path)
    assert report.problems == []
    assert _junction_types(Path(report.net))[junction] == 1
    approach = "30002"  # arm 1's incoming lanelet: a minor arm of the major road (0, 2)
    states = {c.get("state") for c in ET.parse(report.net).getroot().iter("connection") if c.get("from") == approach}
    assert states == {state}
    slowest = min(speed for _lane, _pos, speed in _before_entering(_drive(Path(report.net), approach, tmp_path),
                                                                   approach))
    if control == "yield":
        assert slowest > 1.0
    else:
        assert slowest < HALTING_SPEED_MS


@pytest.mark.parametrize(("control", "stop_back"), [("all_way_stop", 3.0), ("all_way_stop", 9.0), ("stop", 6.0)])
def test_a_car_stops_at_a_stop_line_before_the_lane_end(tmp_path: Path, control: str, stop_back: float) -> None:
    """A ref_line ``stop_back`` metres before the approach lane's end: the lane's stopOffset puts SUMO's stop there,
    and the car's front comes to 0 m/s within 0.3 m of it."""
    _osm, report = _convert(_crossing(control, stop_back), tmp_path)
    assert report.problems == [] and report.max_stop_line_deviation_m <= STOP_LINE_TOLERANCE_M
    approach = "30002"
    offsets = _stop_offsets(Path(report.net))
    assert offsets[f"{approach}_0"] == pytest.approx(stop_back, abs=STOP_LINE_TOLERANCE_M)
    lane_length = sumolib.net.readNet(report.net).getLane(f"{approach}_0").getLength()
    trace = _before_entering(_drive(Path(report.net), approach, tmp_path), approach)
    stopped = [pos for _lane, pos, speed in trace if speed < HALTING_SPEED_MS and pos > 1.0]
    assert stopped, "the car did not stop on its approach"
    assert lane_length - stopped[0] == pytest.approx(stop_back, abs=STOP_LINE_TOLERANCE_M)


def test_report_counts_every_element_and_names_the_ignored(tmp_path: Path, capsys) -> None:
    """`hctrl convert --json`: a traffic light, an unused speed limit and a bare traffic-sign element are named
    with their ids and why; the STOP-sign elements and their stop lines are mapped."""
    osm = _crossing("stop", 4.0).write(tmp_path / "x.osm")
    root = ET.parse(osm).getroot()
    ends = [n.get("id") for n in root.iter("node")][:2]
    for wid, kind, subtype in (("19000", "traffic_light", "red_yellow_green"), ("19001", "traffic_sign", "usW1-1")):
        way = ET.SubElement(root, "way", {"id": wid})
        for ref in ends:
            ET.SubElement(way, "nd", {"ref": ref})
        for k, v in (("type", kind), ("subtype", subtype)):
            ET.SubElement(way, "tag", {"k": k, "v": v})
    for rid, subtype, refers in (("59000", "traffic_light", "19000"), ("59001", "speed_limit", None),
                                 ("59002", "traffic_sign", "19001")):
        rel = ET.SubElement(root, "relation", {"id": rid})
        if refers:
            ET.SubElement(rel, "member", {"type": "way", "ref": refers, "role": "refers"})
        for k, v in (("subtype", subtype), ("type", "regulatory_element"), ("sign_type", "30kmh")):
            ET.SubElement(rel, "tag", {"k": k, "v": v})
    lanelet = next(r for r in root.iter("relation") if r.get("id") == "30002")
    ET.SubElement(lanelet, "member", {"type": "relation", "ref": "59000", "role": "regulatory_element"})
    ET.ElementTree(root).write(osm, encoding="UTF-8", xml_declaration=True)
    assert cli.main(["convert", str(osm), "--out", str(tmp_path / "out"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["problems"] == []
    elements = r["regulatory_elements"]
    assert elements["traffic_light"] == {"read": 1, "mapped": 0, "ignored": [
        {"id": 59000, "why": "the map gives no signal programme: its junction keeps the map's right of way"}]}
    assert elements["speed_limit"] == {"read": 2, "mapped": 1,
                                       "ignored": [{"id": 59001, "why": "no lanelet refers to it"}]}
    assert elements["traffic_sign"]["ignored"] == [
        {"id": 59002, "why": "no SUMO counterpart for subtype 'traffic_sign'"}]
    assert elements["right_of_way"] == {"read": 2, "mapped": 2, "ignored": []}
    assert elements["ref_line"] == {"read": 2, "mapped": 2, "ignored": []}
    assert _junction_types(tmp_path / "out" / "x.net.xml")["priority_stop"] == 1


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(spec=intersections())
def test_generated_intersections_with_stops_convert_with_every_guarantee(spec: MapSpec) -> None:
    """Generated intersections with STOP signs or an all-way stop and stop lines up to 8 m back: no guarantee
    missed, the stop junction of the right type, every stop line within 0.3 m of where its lane stops."""
    with tempfile.TemporaryDirectory() as d:
        _osm, report = _convert(spec, Path(d))
        assert report.problems == [], report.problems
        control, major = spec.params["control"], spec.params["major"]
        types = _junction_types(Path(report.net))
        elements = report.regulatory_elements
        if control == "all_way_stop":
            assert types["allway_stop"] == 1
            assert elements["all_way_stop"] == {"read": 1, "mapped": 1, "ignored": []}
        elif control == "stop" and major is not None:
            assert types["priority_stop"] == 1
        else:
            assert not types["allway_stop"] and not types["priority_stop"]
        lines = elements.get("ref_line", {"read": 0, "mapped": 0})
        assert lines["mapped"] == lines["read"]
        assert report.max_stop_line_deviation_m <= STOP_LINE_TOLERANCE_M
        offsets = _stop_offsets(Path(report.net))
        if lines["read"] and spec.params["stop_back"] > STOP_LINE_TOLERANCE_M:
            assert offsets and all(v == pytest.approx(spec.params["stop_back"], abs=STOP_LINE_TOLERANCE_M)
                                   for v in offsets.values())
        else:
            assert offsets == {}


def _osm_elements(osm: Path) -> Counter:
    root = ET.parse(osm).getroot()
    out: Counter = Counter()
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("type") == "regulatory_element":
            out[tags.get("subtype")] += 1
            out["ref_line"] += 0
    return out


@pytest.mark.parametrize("name", ["DR_USA_Intersection_MA.osm", "DR_USA_Roundabout_FT.osm", "DR_USA_Roundabout_SR.osm",
                                  "TC_BGR_Intersection_VA.osm"])
def test_real_maps_every_element_read_and_accounted_for(interaction_dir: Path, tmp_path: Path, name: str) -> None:
    """Each regulatory element of a real map is read once, mapped or ignored with a reason; the all-way stop's
    junction is an allway_stop node and its lanelets' lanes enter it; no guarantee missed."""
    osm = interaction_dir / "maps" / name
    report = convert_map(osm, tmp_path)
    assert report.problems == []
    counted = {k: v["read"] for k, v in report.regulatory_elements.items() if k != "ref_line"}
    assert counted == {k: v for k, v in _osm_elements(osm).items() if k != "ref_line"}
    for row in report.regulatory_elements.values():
        assert row["mapped"] + len(row["ignored"]) == row["read"]
        assert all(isinstance(x["id"], int) and x["why"] for x in row["ignored"])
    junctions = {j.get("id"): j for j in ET.parse(report.net).getroot().iter("junction")}
    lanes = json.loads(Path(report.lanes).read_text())
    root = ET.parse(osm).getroot()
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("subtype") != "all_way_stop":
            continue
        members = [m.get("ref") for m in rel.iter("member") if m.get("role") == "yield"]
        entered = {j.get("id") for j in junctions.values() if j.get("type") == "allway_stop"}
        assert len(entered) == 1
        inc = set(junctions[entered.pop()].get("incLanes").split())
        assert all(set(lanes[m]) & inc for m in members), "every all-way-stop lanelet enters the allway_stop node"


def test_bundled_maps_carry_no_stop(tmp_path: Path) -> None:
    """The bundled maps have yield signs only: no stop junction, no moved stop position."""
    from hctrl_sumo.paths import MAPS_DIR

    for osm in sorted(MAPS_DIR.glob("*.osm")):
        report = convert_map(osm, tmp_path / osm.stem)
        assert report.problems == []
        types = _junction_types(Path(report.net))
        assert not types["allway_stop"] and not types["priority_stop"]
        assert _stop_offsets(Path(report.net)) == {}
        assert np.isclose(report.max_stop_line_deviation_m, 0.0, atol=STOP_LINE_TOLERANCE_M)
