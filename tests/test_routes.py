"""Task routes found from the routing graph, on the bundled maps and on the real INTERACTION SR and VA maps."""

from __future__ import annotations

from pathlib import Path

import lanelet2.io
import numpy as np
import pytest
from lanelet2.core import AttributeMap, Lanelet, LaneletMap as Lanelet2Map, LineString3d, Point3d
from lanelet2.projection import UtmProjector

from hctrl_sumo.errors import MapError
from hctrl_sumo.maps.lanelet_map import LaneletMap, load_map
from hctrl_sumo.maps.routes import (
    SPACING,
    TASKS,
    TaskRoute,
    classify,
    entry_lanelets,
    exit_lanelets,
    routes_by_task,
    start_pose,
    task_routes,
)
from hctrl_sumo.paths import MAPS_DIR
from helpers import distance_to_polyline

MAP_FILES = {
    "intersection": "hctrl_intersection.osm",
    "roundabout": "hctrl_roundabout.osm",
    "SR": "DR_USA_Roundabout_SR.osm",
    "VA": "TC_BGR_Intersection_VA.osm",
}


@pytest.fixture(scope="module", params=sorted(MAP_FILES))
def mapped(request: pytest.FixtureRequest) -> tuple[LaneletMap, list[TaskRoute]]:
    name = request.param
    folder = MAPS_DIR if name in ("intersection", "roundabout") else request.getfixturevalue("interaction_dir") / "maps"
    lmap = load_map(folder / MAP_FILES[name])
    return lmap, task_routes(lmap)


def test_every_map_has_left_right_and_straight_routes(mapped) -> None:
    lmap, routes = mapped
    grouped = routes_by_task(lmap)
    assert list(grouped) == list(TASKS)
    for task in ("left", "right", "straight"):
        assert grouped[task], f"{lmap.path.name}: no {task} route"
    assert sum(len(v) for v in grouped.values()) == len(routes)
    assert [r.lanelet_ids for r in task_routes(lmap)] == [r.lanelet_ids for r in routes]  # deterministic


def test_bundled_route_counts() -> None:
    counts = {}
    for name in ("intersection", "roundabout"):
        grouped = routes_by_task(load_map(MAPS_DIR / MAP_FILES[name]))
        counts[name] = {task: len(routes) for task, routes in grouped.items()}
    assert counts["intersection"] == {"left": 4, "right": 4, "straight": 4, "uturn": 0}
    assert counts["roundabout"] == {"left": 4, "right": 4, "straight": 4, "uturn": 4}


def test_routes_go_from_entry_to_exit_over_consecutive_lanelets(mapped) -> None:
    lmap, routes = mapped
    graph, layer = lmap.routing_graph, lmap.lanelet_map.laneletLayer
    entries, exits = set(entry_lanelets(lmap)), set(exit_lanelets(lmap))
    for route in routes:
        assert route.entry_id in entries and route.exit_id in exits
        for a, b in zip(route.lanelet_ids, route.lanelet_ids[1:]):
            assert b in {ll.id for ll in graph.following(layer[a])}, f"{a} -> {b} is not a successor"
        first = layer[route.entry_id].centerline[0]
        last = layer[route.exit_id].centerline[-1]
        assert np.hypot(*(route.centerline[0] - (first.x, first.y))) < 1e-6
        assert np.hypot(*(route.centerline[-1] - (last.x, last.y))) < 1e-6


def test_centerlines_are_continuous_and_smooth(mapped) -> None:
    lmap, routes = mapped
    layer = lmap.lanelet_map.laneletLayer
    for route in routes:
        steps = np.hypot(*np.diff(route.centerline, axis=0).T)
        assert steps.max() <= SPACING + 1e-9 and steps.max() < 0.6
        assert np.allclose(np.diff(route.s), steps) and route.s[0] == 0.0
        assert route.length == pytest.approx(route.s[-1])
        # No kink at lanelet joins: the heading turns at most 0.35 rad per metre (radius >= ~3 m).
        assert np.max(np.abs(np.diff(route.heading)) / steps) < 0.35
        # Smoothing keeps the route on the lanelets' own centrelines.
        raw = np.vstack([[(p.x, p.y) for p in layer[i].centerline] for i in route.lanelet_ids])
        assert distance_to_polyline(route.centerline, raw).max() < 0.35


def test_project_round_trips_point_at(mapped) -> None:
    _, routes = mapped
    for route in routes:
        for s in np.linspace(0.0, route.length, 57):
            x, y, heading = route.point_at(s)
            s_back, d = route.project(np.array([x, y]))
            assert s_back == pytest.approx(s, abs=1e-6) and d == pytest.approx(0.0, abs=1e-6)
            if 2.0 < s < route.length - 2.0:
                left = np.array([x - np.sin(heading), y + np.cos(heading)])  # 1 m to the left
                s_left, d_left = route.project(left, s_hint=s)
                assert d_left == pytest.approx(1.0, abs=0.05) and s_left == pytest.approx(s, abs=0.3)


def test_bounds_lie_on_their_sides(mapped) -> None:
    _, routes = mapped
    for route in routes:
        for bound, sign in ((route.left_bound, 1.0), (route.right_bound, -1.0)):
            for point in bound:
                s, d = route.project(point)
                if 0.0 < s < route.length:
                    side = "left" if sign > 0 else "right"
                    assert sign * d > 0.5, f"{route.lanelet_ids}: a {side} bound point at d={d}"


def test_start_pose_is_at_the_entry_heading_along_the_route(mapped) -> None:
    _, routes = mapped
    for route in routes:
        x, y, heading = start_pose(route)
        assert np.allclose((x, y), route.centerline[0])
        ahead = route.centerline[4] - route.centerline[0]
        assert abs(np.angle(np.exp(1j * (heading - np.arctan2(ahead[1], ahead[0]))))) < 0.05


def test_bundled_intersection_tasks_match_the_geometry() -> None:
    routes = task_routes(load_map(MAPS_DIR / MAP_FILES["intersection"]))
    # Coming from the east (heading west), north is to the right, south to the left.
    from_east = [r for r in routes if r.centerline[0, 0] > 150.0]
    tasks = {r.task: tuple(np.round(r.centerline[-1]).astype(int)) for r in from_east}
    assert set(tasks) == {"left", "right", "straight"}
    assert tasks["right"][1] > 150 and tasks["left"][1] < 50 and tasks["straight"][0] < 50


def test_uturn_projection_keeps_to_the_hinted_part() -> None:
    route = routes_by_task(load_map(MAPS_DIR / MAP_FILES["roundabout"]))["uturn"][0]
    # Along the leg the exit runs 3.5 m to the entry's left: a point 2 m to the entry's left is nearer the exit.
    x, y, heading = route.point_at(30.0)
    probe = np.array([x - 2.0 * np.sin(heading), y + 2.0 * np.cos(heading)])
    assert route.project(probe)[0] > route.length - 100.0
    s, d = route.project(probe, s_hint=30.0)
    assert s == pytest.approx(30.0, abs=0.3) and d == pytest.approx(2.0, abs=0.05)


def test_classify_thresholds() -> None:
    deg = np.radians
    assert [classify(deg(a)) for a in (0, 44, -44, 45, 134, -45, -134, 135, -135, 200)] == [
        "straight", "straight", "straight", "left", "left", "right", "right", "uturn", "uturn", "uturn",
    ]


def test_map_without_entries_is_an_error(tmp_path: Path) -> None:
    # A closed ring: every lanelet has a predecessor and a successor, so there is no way in or out.
    lm = Lanelet2Map()
    ids = iter(range(1, 1000))
    angles = np.linspace(0.0, 2.0 * np.pi, 5)[:-1]

    def ring_point(radius: float, a: float) -> Point3d:
        return Point3d(next(ids), 50.0 + radius * np.cos(a), 50.0 + radius * np.sin(a), 0.0)

    inner = [ring_point(18.0, a) for a in angles]
    outer = [ring_point(22.0, a) for a in angles]
    for k in range(4):
        j = (k + 1) % 4
        mid = 0.5 * (angles[k] + (angles[j] if j else 2.0 * np.pi))
        curb = AttributeMap({"type": "curbstone"})
        left = LineString3d(next(ids), [inner[k], ring_point(18.0, mid), inner[j]], curb)
        right = LineString3d(next(ids), [outer[k], ring_point(22.0, mid), outer[j]], curb)
        attrs = AttributeMap({"type": "lanelet", "subtype": "road", "one_way": "yes", "location": "urban"})
        lm.add(Lanelet(next(ids), left, right, attrs))
    path = tmp_path / "ring.osm"
    lanelet2.io.write(str(path), lm, UtmProjector(lanelet2.io.Origin(0.0, 0.0)))
    with pytest.raises(MapError, match=r"ring\.osm: no exit of the map can be reached from any entry"):
        task_routes(load_map(path))
