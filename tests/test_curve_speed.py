"""Curve speeds: every lane of a converted network is no faster than its curvature allows, nor than the map."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import sumolib
from hypothesis import given, settings
from hypothesis import strategies as st

from hctrl_sumo.maps.curve_speed import LATERAL_ACCEL_M_S2, curvature, curve_speed
from hctrl_sumo.maps.lanelet_map import load_map
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.network import network_for


def _arc(radius: float, turn_rad: float, spacing: float = 1.0) -> np.ndarray:
    n = max(int(np.ceil(radius * turn_rad / spacing)), 2)
    a = np.linspace(0.0, turn_rad, n + 1)
    return np.column_stack((radius * np.sin(a), radius * (1.0 - np.cos(a))))


@settings(max_examples=60, deadline=None)
@given(radius=st.floats(6.0, 120.0), turn=st.floats(0.5, 3.0), limit=st.floats(3.0, 30.0),
       jitter=st.floats(0.0, 0.01), seed=st.integers(0, 2**16))
def test_an_arc_is_driven_at_the_speed_of_its_radius(radius: float, turn: float, limit: float, jitter: float,
                                                     seed: int) -> None:
    line = _arc(radius, turn)
    # a drawn centreline's noise, up to 1 cm: on radii where the bound matters (up to 120 m), within 10 %
    line = line + np.random.default_rng(seed).normal(0.0, jitter, line.shape)
    expected = min(limit, np.sqrt(LATERAL_ACCEL_M_S2 * radius))
    assert curve_speed(line, limit) == pytest.approx(expected, rel=0.1)


def test_straight_jittered_short_and_cornered_shapes() -> None:
    straight = np.column_stack((np.linspace(0, 60, 61), np.random.default_rng(0).normal(0, 0.02, 61)))
    assert curve_speed(straight, 13.89) == pytest.approx(13.89, rel=0.02)
    assert curve_speed(np.array([[0.0, 0.0], [0.4, 0.3], [0.6, 0.0]]), 11.0) == 11.0  # under 1 m: no curvature
    assert curve_speed(np.array([[0.0, 0.0]]), 11.0) == 11.0
    # A right-angle corner between two 10 m legs is driven like an arc turning 90 degrees over 8 m.
    corner = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    assert curvature(corner).max() == pytest.approx((np.pi / 2) / 8.0)
    assert curve_speed(corner, 50.0) == pytest.approx(np.sqrt(LATERAL_ACCEL_M_S2 * 8.0 / (np.pi / 2)))


def _map_limit(osm: Path) -> float:
    lmap = load_map(osm)
    return max(lmap.traffic_rules.speedLimit(ll).speedLimit / 3.6 for ll in lmap.lanelet_map.laneletLayer)


def _shape(text: str | None) -> np.ndarray:
    """A plain-XML shape; none (a connection through a plain node) is a point."""
    return np.array([[float(v) for v in p.split(",")] for p in (text or "0,0").split()])


def _check_network(osm: Path) -> dict[str, int]:
    """Every lane and connection of the plain XML the converter wrote is within its curvature's bound at every
    point of its shape and within the map's limit, and the network built from it carries those speeds."""
    files = network_for(osm)
    stem = files.net.name[: -len(".net.xml")]
    limit = _map_limit(osm)
    edges = ET.parse(files.net.parent / f"{stem}.edg.xml").getroot()
    cons = ET.parse(files.net.parent / f"{stem}.con.xml").getroot().findall("connection")
    net = sumolib.net.readNet(str(files.net), withInternal=True)
    counts = {"lanes": 0, "connections": 0, "curve_bound": 0}
    written: list[tuple[float, np.ndarray, float, object]] = []
    for edge in edges.findall("edge"):
        for lane in edge.findall("lane"):
            written.append((float(lane.get("speed")), _shape(lane.get("shape")), float(edge.get("speed")),
                            net.getLane(f"{edge.get('id')}_{lane.get('index')}")))
    for con in cons:
        via = net.getEdge(con.get("from")).getLanes()[int(con.get("fromLane"))]
        links = [c for c in via.getOutgoing() if c.getToLane().getID() == f"{con.get('to')}_{con.get('toLane')}"]
        written.append((float(con.get("speed")), _shape(con.get("shape")), limit, net.getLane(links[0].getViaLaneID())))
    for speed, shape, lane_limit, lane in written:
        radius = 1.0 / np.maximum(curvature(shape), 1e-12)
        assert np.all(speed <= np.sqrt(LATERAL_ACCEL_M_S2 * radius) + 1e-3), (lane.getID(), speed, radius.min())
        assert speed <= min(lane_limit, limit) + 1e-3
        if lane_limit == limit:  # the bound itself wherever it is below the map's limit
            assert speed == pytest.approx(curve_speed(shape, limit), abs=1e-3)
        assert lane.getSpeed() == pytest.approx(speed, abs=0.01), lane.getID()  # netconvert kept it
        counts["curve_bound"] += speed < limit - 0.01
    counts["lanes"], counts["connections"] = len(written) - len(cons), len(cons)
    return counts


@pytest.mark.parametrize("name", ["hctrl_roundabout", "hctrl_intersection"])
def test_bundled_networks_lane_speeds_follow_their_curvature(name: str) -> None:
    counts = _check_network(MAPS_DIR / f"{name}.osm")
    # The roundabout's ring and every turn through the intersection are slower than the map's limit.
    assert counts["connections"] > 0 and counts["curve_bound"] >= 0.3 * (counts["lanes"] + counts["connections"])


def test_sr_network_lane_speeds_follow_their_curvature(interaction_dir: Path) -> None:
    counts = _check_network(interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm")
    assert counts["connections"] > 0 and counts["curve_bound"] >= 0.2 * (counts["lanes"] + counts["connections"])
