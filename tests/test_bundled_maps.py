"""The bundled Lanelet2 maps: INTERACTION tagging and projection, clean lanelets, routing, right of way, and
that the committed files are what the generator writes."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.maps.lanelet_map import LaneletMap, load_map
from hctrl_sumo.maps.routes import entry_lanelets, exit_lanelets
from hctrl_sumo.paths import MAPS_DIR, ROOT
from helpers import distance_to_polyline

MAPS = {"hctrl_intersection.osm": 50.0, "hctrl_roundabout.osm": 30.0}  # map -> speed limit, km/h
LANE_WIDTH = 3.5


@pytest.fixture(scope="module", params=sorted(MAPS))
def bundled(request: pytest.FixtureRequest) -> LaneletMap:
    return load_map(MAPS_DIR / request.param)


def _xy(linestring) -> np.ndarray:
    return np.array([(p.x, p.y) for p in linestring])


def _self_intersections(poly: np.ndarray) -> int:
    """Number of pairs of non-adjacent edges of the closed polygon ``poly`` that properly cross."""
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a

    def side(o, v, p):
        return v[..., 0] * (p[..., 1] - o[..., 1]) - v[..., 1] * (p[..., 0] - o[..., 0])

    s1 = side(a[:, None], d[:, None], a[None, :]) * side(a[:, None], d[:, None], b[None, :])
    s2 = side(a[None, :], d[None, :], a[:, None]) * side(a[None, :], d[None, :], b[:, None])
    n = len(poly)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    return int(np.sum((s1[i, j] < -1e-9) & (s2[i, j] < -1e-9) & keep))


def test_loads_with_interaction_tagging_and_projection(bundled: LaneletMap) -> None:
    lm = bundled.lanelet_map
    assert len(lm.laneletLayer) >= 20
    for ll in lm.laneletLayer:
        attrs = dict(ll.attributes)
        assert attrs == {"type": "lanelet", "subtype": "road", "one_way": "yes", "location": "urban"}, ll.id
        for bound in (ll.leftBound, ll.rightBound):
            assert bound.attributes["type"] in {"line_thin", "curbstone", "virtual"}, bound.id
    assert bundled.routing_graph.checkValidity() == []
    # The speed limit of the map's speed_limit element is what lanelet2's traffic rules read.
    limits = {round(bundled.traffic_rules.speedLimit(ll).speedLimit, 6) for ll in lm.laneletLayer}
    assert limits == {MAPS[bundled.path.name]}
    # Nodes in lat/lon near (0, 0); with UtmProjector(Origin(0, 0)) the map lies within a few hundred metres.
    text = bundled.path.read_text()
    latlon = np.array(re.findall(r'lat="([-0-9.e]+)" lon="([-0-9.e]+)"', text), dtype=float)
    assert len(latlon) == len(lm.pointLayer) and np.abs(latlon).max() < 0.003
    xy = np.array([(p.x, p.y) for p in lm.pointLayer])
    assert xy.min() > 0.0 and xy.max() < 250.0


def test_lanelets_are_clean(bundled: LaneletMap) -> None:
    for ll in bundled.lanelet_map.laneletLayer:
        left, right = _xy(ll.leftBound), _xy(ll.rightBound)
        poly = np.vstack([left, right[::-1]])
        assert _self_intersections(poly) == 0, f"lanelet {ll.id} self-intersects"
        # Left bound, then right bound backwards, runs clockwise when the left bound is on the left.
        area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        assert area < 0.0, f"lanelet {ll.id}: boundaries on the wrong sides"
        width = distance_to_polyline(left, right)
        assert np.allclose(width, LANE_WIDTH, atol=0.05), f"lanelet {ll.id}: width {width.min()}..{width.max()}"
        gaps = np.linalg.norm(np.diff(_xy(ll.centerline), axis=0), axis=1)
        curved = np.ptp(np.unwrap(np.arctan2(*np.diff(left, axis=0).T[::-1]))) > 1e-6
        assert gaps.max() <= (2.0 if curved else 5.0) + 1e-6


def test_four_entries_and_exits_each_reaching_every_exit(bundled: LaneletMap) -> None:
    graph, layer = bundled.routing_graph, bundled.lanelet_map.laneletLayer
    entries, exits = entry_lanelets(bundled), exit_lanelets(bundled)
    assert (len(entries), len(exits)) == (4, 4)
    for entry in entries:
        reached = {e for e in exits if graph.shortestPath(layer[entry], layer[e], 0, False) is not None}
        # An exit on the entry's own leg starts where the entry ends: the U-turn, which only the roundabout allows.
        own_leg = {e for e in exits if _xy(layer[e].leftBound)[0].tolist() == _xy(layer[entry].leftBound)[-1].tolist()}
        if bundled.path.name == "hctrl_roundabout.osm":
            assert reached == set(exits)
        else:
            assert len(own_leg) == 1 and reached == set(exits) - own_leg


def test_right_of_way_elements_with_yield_lanelets(bundled: LaneletMap) -> None:
    lm, graph = bundled.lanelet_map, bundled.routing_graph
    elements = [r for r in lm.regulatoryElementLayer if r.attributes["subtype"] == "right_of_way"]
    assert elements
    yielding = {ll.id for r in elements for ll in r.yieldLanelets()}
    for r in elements:
        assert r.yieldLanelets() and r.rightOfWayLanelets()
        for ll in [*r.yieldLanelets(), *r.rightOfWayLanelets()]:
            assert r.id in {e.id for e in lm.laneletLayer[ll.id].regulatoryElements}
    entries = set(entry_lanelets(bundled))
    if bundled.path.name == "hctrl_roundabout.osm":
        # Every entry yields to the circle lanelet that merges into the same successor.
        for r in elements:
            (entry,), (circle,) = r.yieldLanelets(), r.rightOfWayLanelets()
            assert {ll.id for ll in graph.previous(entry)} <= entries
            assert [ll.id for ll in graph.following(entry)] == [ll.id for ll in graph.following(circle)]
        assert len(yielding) == 4
    else:
        # All lanelets leaving the minor road's approaches (north, south: largest |dy|) yield.
        approach = {e: _xy(lm.laneletLayer[e].centerline)[-1] for e in entries}
        minor = [e for e, end in approach.items() if abs(end[1] - 100.0) > abs(end[0] - 100.0)]
        minor_box = {ll.id for e in minor for ll in graph.following(lm.laneletLayer[e])}
        assert len(minor_box) == 6 and minor_box <= yielding
        # Every left turn yields too (to oncoming traffic).
        assert len(yielding) == 8


def _snapshot(lmap: LaneletMap) -> dict:
    lm = lmap.lanelet_map
    return {
        "points": {p.id: (p.x, p.y) for p in lm.pointLayer},
        "lines": {ls.id: ([p.id for p in ls], dict(ls.attributes)) for ls in lm.lineStringLayer},
        "lanelets": {
            ll.id: (ll.leftBound.id, ll.rightBound.id, dict(ll.attributes), sorted(r.id for r in ll.regulatoryElements))
            for ll in lm.laneletLayer
        },
        "regulatory": {
            r.id: (
                dict(r.attributes),
                sorted(ll.id for ll in getattr(r, "yieldLanelets", list)()),
                sorted(ll.id for ll in getattr(r, "rightOfWayLanelets", list)()),
            )
            for r in lm.regulatoryElementLayer
        },
    }


def test_committed_maps_are_what_the_generator_writes(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, str(ROOT / "maps" / "build_maps.py"), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert sorted(Path(line).name for line in result.stdout.split()) == sorted(MAPS)
    for name in MAPS:
        fresh, committed = _snapshot(load_map(tmp_path / name)), _snapshot(load_map(MAPS_DIR / name))
        assert fresh["points"].keys() == committed["points"].keys()
        coords = np.array([fresh["points"][i] for i in sorted(fresh["points"])])
        committed_coords = np.array([committed["points"][i] for i in sorted(committed["points"])])
        assert np.abs(coords - committed_coords).max() < 1e-6
        for layer in ("lines", "lanelets", "regulatory"):
            assert fresh[layer] == committed[layer], f"{name}: {layer} differ; run python maps/build_maps.py"
