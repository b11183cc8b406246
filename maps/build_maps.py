"""Build the project's bundled Lanelet2 maps, ``hctrl_intersection.osm`` and ``hctrl_roundabout.osm``.

Run ``python maps/build_maps.py [--out DIR]`` (default: the folder of this script). The maps are authored in
projected metres and built with lanelet2's own primitives, then written with ``lanelet2.io.write`` through
``UtmProjector(Origin(0, 0))``, so their tagging and projection are those of the INTERACTION maps:

- lanelets ``type=lanelet, subtype=road, one_way=yes, location=urban``, all referring to one ``speed_limit``;
- boundaries ``line_thin`` (centre lines), ``curbstone`` (road edges) and ``virtual`` (inside junction areas);
- ``right_of_way`` regulatory elements whose ``yield`` lanelets give way to their ``right_of_way`` lanelets.

Right-hand traffic. Neighbouring lanelets share boundary line strings and points, so that lanelet2's routing
graph links them. The output is deterministic: the same script always writes the same files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import lanelet2.io
import numpy as np
from lanelet2.core import (
    AttributeMap,
    Lanelet,
    LaneletMap,
    LineString3d,
    Point3d,
    RightOfWay,
    SpeedLimit,
    TrafficSignsWithType,
)
from lanelet2.projection import UtmProjector

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from hctrl_sumo.fileio import staging_dir  # noqa: E402

LANE_WIDTH = 3.5  # m, every lane of both maps
CURVE_SPACING = 1.5  # m, largest distance between points on curved boundaries
STRAIGHT_SPACING = 5.0  # m, largest distance between points on straight boundaries

# Intersection: the major road runs east-west, the minor road north-south.
INTERSECTION_CENTRE = np.array([100.0, 100.0])  # m
INTERSECTION_BOX_HALF = 10.0  # m, half the side of the junction box (legs start at its edge)
INTERSECTION_LEG = 70.0  # m, length of every leg
INTERSECTION_MAJOR_ARMS = (0, 2)  # arm indices (0 east, 1 north, 2 west, 3 south) of the major road

# Roundabout: counter-clockwise circulation.
ROUNDABOUT_CENTRE = np.array([110.0, 110.0])  # m
ROUNDABOUT_RADIUS = 20.0  # m, radius of the circulating lane's centreline
ROUNDABOUT_LEG = 70.0  # m, length of every leg
ROUNDABOUT_SPLIT = np.radians(30.0)  # exits leave this angle before an arm's axis, entries merge this angle after


def _rot90(v: np.ndarray) -> np.ndarray:
    """``v`` turned 90 degrees counter-clockwise (the left normal of a direction)."""
    return np.array([-v[1], v[0]])


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def _segment(p: np.ndarray, q: np.ndarray, spacing: float = STRAIGHT_SPACING) -> np.ndarray:
    """Points from ``p`` to ``q`` on a straight line, at most ``spacing`` metres apart."""
    n = max(1, int(np.ceil(np.linalg.norm(q - p) / spacing)))
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return p + t * (q - p)


def _arc(centre: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Points on the shorter circular arc around ``centre`` from ``p`` to ``q`` (equal radii)."""
    radius = np.linalg.norm(p - centre)
    assert abs(radius - np.linalg.norm(q - centre)) < 1e-9, "arc ends at different radii"
    a0 = np.arctan2(*(p - centre)[::-1])
    sweep = (np.arctan2(*(q - centre)[::-1]) - a0 + np.pi) % (2.0 * np.pi) - np.pi
    n = max(2, int(np.ceil(abs(sweep) * radius / CURVE_SPACING)))
    angles = a0 + sweep * np.linspace(0.0, 1.0, n + 1)
    pts = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    pts[0], pts[-1] = p, q  # exact ends, so they meet the neighbouring boundaries' points
    return pts


def _circle_arc(centre: np.ndarray, radius: float, a0: float, a1: float) -> np.ndarray:
    """Points on a counter-clockwise arc of ``radius`` from angle ``a0`` to ``a1`` (radians, a1 > a0)."""
    n = max(2, int(np.ceil((a1 - a0) * radius / CURVE_SPACING)))
    angles = np.linspace(a0, a1, n + 1)
    return centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])


def _polylines_conflict(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two centrelines cross, or merge into the same end point; a shared start (diverging) is not a conflict."""
    if np.allclose(a[-1], b[-1], atol=1e-6):
        return True
    if np.allclose(a[0], b[0], atol=1e-6):
        return False
    p, r = a[:-1], np.diff(a, axis=0)
    q, s = b[:-1], np.diff(b, axis=0)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]
    qp = q[None, :, :] - p[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]) / denom
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return bool(hit.any())


class _MapBuilder:
    """Creates lanelet2 primitives with INTERACTION-style ids and tags; equal coordinates share one point."""

    def __init__(self, speed_limit: str) -> None:
        self.map = LaneletMap()
        self._points: dict[tuple[int, int], Point3d] = {}
        self._ids = {"point": 1000, "line": 10000, "lanelet": 30000, "regulatory": 50000}
        self.centrelines: dict[int, np.ndarray] = {}
        self.speed_limit = SpeedLimit(
            self._next("regulatory"),
            AttributeMap({"type": "regulatory_element", "subtype": "speed_limit", "sign_type": speed_limit}),
            TrafficSignsWithType([]),
        )
        # lanelet2 retags a new SpeedLimit as a traffic sign; INTERACTION maps keep subtype=speed_limit.
        self.speed_limit.attributes["subtype"] = "speed_limit"

    def _next(self, kind: str) -> int:
        value = self._ids[kind]
        self._ids[kind] += 1
        return value

    def _point(self, xy: np.ndarray) -> Point3d:
        key = (int(round(xy[0] * 1000.0)), int(round(xy[1] * 1000.0)))  # mm grid: shared ends are one point
        if key not in self._points:
            self._points[key] = Point3d(self._next("point"), float(xy[0]), float(xy[1]), 0.0)
        return self._points[key]

    def line(self, xy: np.ndarray, kind: str, subtype: str | None = None) -> LineString3d:
        """A boundary line string through the points ``xy`` ((N, 2) metres) tagged ``type=kind``."""
        attrs = {"type": kind} if subtype is None else {"type": kind, "subtype": subtype}
        return LineString3d(self._next("line"), [self._point(p) for p in xy], AttributeMap(attrs))

    def lanelet(self, left: LineString3d, right: LineString3d, centre: np.ndarray) -> Lanelet:
        """A road lanelet between ``left`` and ``right``; ``centre`` is its design centreline (for conflicts)."""
        attrs = AttributeMap({"type": "lanelet", "subtype": "road", "one_way": "yes", "location": "urban"})
        ll = Lanelet(self._next("lanelet"), left, right, attrs)
        ll.addRegulatoryElement(self.speed_limit)
        self.map.add(ll)
        self.centrelines[ll.id] = centre
        return ll

    def right_of_way(self, priority: list[Lanelet], yielding: list[Lanelet], stop_line: LineString3d | None) -> None:
        """A ``right_of_way`` element: ``yielding`` give way to ``priority``; every one of them refers to it."""
        attrs = AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"})
        element = RightOfWay(self._next("regulatory"), attrs, priority, yielding, stop_line)
        for ll in priority + yielding:
            ll.addRegulatoryElement(element)
        self.map.add(element)

    def conflicting(self, a: Lanelet, b: Lanelet) -> bool:
        return _polylines_conflict(self.centrelines[a.id], self.centrelines[b.id])


def build_intersection() -> LaneletMap:
    """A four-leg urban intersection: one lane in and one lane out per leg, left/straight/right through the box.

    The minor road (north-south) yields to the major road (east-west); every left turn yields to the oncoming
    straight and right-turn traffic.
    """
    b = _MapBuilder(speed_limit="50kmh")
    c, h, w = INTERSECTION_CENTRE, INTERSECTION_BOX_HALF, LANE_WIDTH
    u = [_unit(k * np.pi / 2.0) for k in range(4)]  # outward direction of arm k
    n = [_rot90(v) for v in u]
    incoming: list[Lanelet] = []
    for k in range(4):
        near, far = c + h * u[k], c + (h + INTERSECTION_LEG) * u[k]
        centre_line = b.line(_segment(near, far), "line_thin", "solid")
        curb_in = b.line(_segment(far + w * n[k], near + w * n[k]), "curbstone", "low")
        curb_out = b.line(_segment(near - w * n[k], far - w * n[k]), "curbstone", "low")
        incoming.append(b.lanelet(centre_line.invert(), curb_in, _segment(far + 0.5 * w * n[k], near + 0.5 * w * n[k])))
        b.lanelet(centre_line, curb_out, _segment(near - 0.5 * w * n[k], far - 0.5 * w * n[k]))

    box: dict[tuple[int, int], Lanelet] = {}
    for i in range(4):
        for turn in (1, 2, 3):  # right, straight, left
            j = (i + turn) % 4
            ends = [(c + h * u[i] + off * n[i], c + h * u[j] - off * n[j]) for off in (0.0, 0.5 * w, w)]
            if turn == 2:
                left, centre, right = (_segment(p, q, 2.0) for p, q in ends)
            else:
                corner = c + h * u[i] + h * u[j]
                left, centre, right = (_arc(corner, p, q) for p, q in ends)
            right_kind = ("curbstone", "low") if turn == 1 else ("virtual", None)
            box[i, j] = b.lanelet(b.line(left, "virtual"), b.line(right, *right_kind), centre)

    def stop_line(arm: int) -> LineString3d:
        ll = incoming[arm]
        pts = np.array([[ll.leftBound[-1].x, ll.leftBound[-1].y], [ll.rightBound[-1].x, ll.rightBound[-1].y]])
        return b.line(pts, "stop_line")

    major = [ll for (i, _), ll in box.items() if i in INTERSECTION_MAJOR_ARMS]
    for i in range(4):
        if i not in INTERSECTION_MAJOR_ARMS:
            yielding = [box[i, (i + t) % 4] for t in (1, 2, 3)]
            priority = [m for m in major if any(b.conflicting(m, y) for y in yielding)]
            b.right_of_way(priority, yielding, stop_line(i))
    for i in range(4):
        opposite = (i + 2) % 4
        left_turn = box[i, (i + 3) % 4]
        oncoming = [box[opposite, i], box[opposite, (opposite + 1) % 4]]  # straight and right turn
        b.right_of_way([m for m in oncoming if b.conflicting(m, left_turn)], [left_turn], None)
    return b.map


def build_roundabout() -> LaneletMap:
    """A four-leg single-lane roundabout; each leg has an entry and an exit, entries yield to the circle."""
    b = _MapBuilder(speed_limit="30kmh")
    c, w, radius, split = ROUNDABOUT_CENTRE, LANE_WIDTH, ROUNDABOUT_RADIUS, ROUNDABOUT_SPLIT
    # Entries and exits are circular arcs tangent to their leg and to the circle at the split angle, so that all
    # boundaries are concentric arcs: their radius and the distance of the legs from the centre follow from that.
    turn_radius = (radius * np.sin(split) - 0.5 * w) / (1.0 - np.sin(split))
    d = (radius + turn_radius) * np.cos(split)
    arm_angles = [k * np.pi / 2.0 for k in range(4)]
    # Split points of the circle in counter-clockwise order: exit of arm k, then entry of arm k.
    splits = [a + s for a in arm_angles for s in (-split, split)]
    splits = splits[1:] + [splits[0] + 2.0 * np.pi]  # start at arm 0's entry so every segment has a1 > a0
    ring: list[Lanelet] = []  # ring[m] runs from splits[m] to splits[m + 1]
    for m in range(len(splits)):
        a0, a1 = splits[m], splits[(m + 1) % len(splits)]
        a1 += 2.0 * np.pi if a1 <= a0 else 0.0
        is_arm_front = m % 2 == 1  # from an arm's exit to the same arm's entry: the edge is open to the leg
        inner = b.line(_circle_arc(c, radius - 0.5 * w, a0, a1), "curbstone", "low")
        outer_kind = ("virtual", None) if is_arm_front else ("curbstone", "low")
        outer = b.line(_circle_arc(c, radius + 0.5 * w, a0, a1), *outer_kind)
        ring.append(b.lanelet(inner, outer, _circle_arc(c, radius, a0, a1)))

    for k, a in enumerate(arm_angles):
        u = _unit(a)
        n = _rot90(u)
        near, far = c + d * u, c + (d + ROUNDABOUT_LEG) * u
        centre_line = b.line(_segment(near, far), "line_thin", "solid")
        curb_in = b.line(_segment(far + w * n, near + w * n), "curbstone", "low")
        curb_out = b.line(_segment(near - w * n, far - w * n), "curbstone", "low")
        b.lanelet(centre_line.invert(), curb_in, _segment(far + 0.5 * w * n, near + 0.5 * w * n))
        b.lanelet(centre_line, curb_out, _segment(near - 0.5 * w * n, far - 0.5 * w * n))

        a_in, a_out = a + split, a - split
        ring_in = [c + (radius + off) * _unit(a_in) for off in (-0.5 * w, 0.0, 0.5 * w)]
        ring_out = [c + (radius + off) * _unit(a_out) for off in (-0.5 * w, 0.0, 0.5 * w)]
        leg_in = [near + off * n for off in (0.0, 0.5 * w, w)]
        leg_out = [near - off * n for off in (0.0, 0.5 * w, w)]
        pivot_in = near + (turn_radius + 0.5 * w) * n
        left, centre, right = (_arc(pivot_in, p, q) for p, q in zip(leg_in, ring_in))
        entry = b.lanelet(b.line(left, "virtual"), b.line(right, "curbstone", "low"), centre)
        # The give-way line lies where the entry reaches the circle's outer edge.
        at = int(np.argmax(np.linalg.norm(centre - c, axis=1) <= radius + 0.5 * w))
        give_way = b.line(np.array([left[at], right[at]]), "stop_line")
        # The ring segment that ends at this entry's merge point.
        circulating = next(ll for ll in ring if np.allclose(b.centrelines[ll.id][-1], centre[-1], atol=1e-6))
        b.right_of_way([circulating], [entry], give_way)

        pivot_out = near - (turn_radius + 0.5 * w) * n
        left, centre, right = (_arc(pivot_out, p, q) for p, q in zip(ring_out, leg_out))
        b.lanelet(b.line(left, "virtual"), b.line(right, "curbstone", "low"), centre)
    return b.map


MAPS = {"hctrl_intersection.osm": build_intersection, "hctrl_roundabout.osm": build_roundabout}


def write_maps(out: Path) -> list[Path]:
    """Build both maps and write them into ``out`` (atomically: both files appear only if both succeed).

    :param out: target folder, created if needed.
    :returns: the written paths.
    """
    projector = UtmProjector(lanelet2.io.Origin(0.0, 0.0))
    with staging_dir(out) as stage:
        for name, build in MAPS.items():
            lanelet2.io.write(str(stage / name), build(), projector)
    return [out / name for name in MAPS]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent, help="output folder")
    args = parser.parse_args(argv)
    for path in write_maps(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
