"""SUMO nodes of the converted topology and their outlines.

netconvert cuts every lane of an edge where it meets the outline (``shape``) of the edge's end node: at the
farthest point from the node at which the lane meets the outline's border, or, when the lane does not reach
the outline, it moves the lane's end onto it along the prolonged end segment. A lane keeps its written shape,
and so its lanelet's centreline, only when the outline meets it at its end point and nowhere else (or not at
all, prolonged ends included). An outline through the lane ends in order of angle has that property for most
nodes; but a lane end that lies inside the outline of the others (lanes of one edge ending at staggered places,
nearly collinear ends) or a lane that runs back across the outline (a short piece between close junctions)
is cut, by as much as the lane's length; and netconvert's own rounding makes a lane that runs within
millimetres of the outline meet it there. So each candidate outline is tested as netconvert would cut with it,
and must also keep clear of every lane (:data:`CLEARANCE_M`, or :data:`CLEARANCE_ANGLE_DEG` near the lane's
end); the first that passes is written:

1. the lane ends in order of angle around their centroid (when that spans an area);
2. a star: each lane end a tip, joined through points close to the centre;
3. a small triangle near the centre (up to 20 m from it, where lanes prolonged across the junction leave no room
   closer) that neither the lanes nor their prolonged end segments meet, lying at least
   :data:`CLEARANCE_ANGLE_DEG` off each prolongation as seen from the lane's end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hctrl_sumo.maps import sumo_geometry as geo

#: An outline through the lane ends in order of angle is used only when it spans at least this, square metres.
MIN_NODE_AREA_M2 = 0.5
#: Distance of a star's inner points from its centre, at most, metres.
STAR_INNER_M = 0.05
#: A single lane end (a continuation, a dead end): the star's centre lies this far beside it, metres.
STAR_OFFSET_M = 0.1
#: Side of the last-resort triangle, metres.
TRIANGLE_M = 0.02
#: A lane cut by less than this keeps its shape (coordinates are written to the millimetre), metres.
CUT_TOLERANCE_M = 0.005
#: Distance an outline keeps from a lane, away from the lane's end, metres.
CLEARANCE_M = 0.05
#: Near its end, a lane leaves the outline at least at this angle (the clearance grows with it), and the
#: last-resort triangle lies at least this far off the lane's prolongation, degrees.
CLEARANCE_ANGLE_DEG = 5.0
#: Spacing of the lane points tested for clearance, metres.
CLEARANCE_STEP_M = 0.1
#: How far netconvert prolongs a lane's end segments when looking for the outline, metres (NBEdge::startShapeAt).
NETCONVERT_EXTRAPOLATION_M = 100.0


@dataclass
class Node:
    """A SUMO node.

    :param ends: the shapes of the edge lanes that start or end here, each oriented away from the node.
    """

    id: str
    x: float
    y: float
    junction: bool
    incoming: list[str] = field(default_factory=list)
    outgoing: list[str] = field(default_factory=list)
    ends: list[np.ndarray] = field(default_factory=list)

    def shape(self) -> np.ndarray:
        """The node's outline: the first candidate (module docstring) with which netconvert cuts no lane."""
        ends = [np.round(e, 3) for e in self.ends]
        candidates = [c for c in (_angle_ring(ends), _star(ends)) if c is not None]
        for ring in candidates:
            if max_cut(ring, ends) <= CUT_TOLERANCE_M and _clear_of(ring, ends):
                return ring
        triangle = _clear_triangle(ends)
        if triangle is not None:
            return triangle
        return min(candidates, key=lambda ring: max_cut(ring, ends))


def max_cut(ring: np.ndarray, ends: list[np.ndarray]) -> float:
    """The longest stretch netconvert would cut off a lane end (or add to it) with the outline ``ring``, metres.

    :param ring: the node outline.
    :param ends: lane shapes oriented away from the node.
    """
    worst = 0.0
    for lane in ends:
        met = geo.crossings(lane, ring)
        if met.size:
            worst = max(worst, float(met.max()))
            continue
        met = geo.crossings(geo.extended(lane, NETCONVERT_EXTRAPOLATION_M), ring)
        if met.size:  # netconvert moves the end onto the outline along the prolonged segment
            worst = max(worst, abs(float(met.max()) - NETCONVERT_EXTRAPOLATION_M))
    return worst


def _clear_of(ring: np.ndarray, ends: list[np.ndarray]) -> bool:
    """Whether every lane, past its end point, lies outside ``ring`` and keeps the clearance from its border."""
    closed = np.vstack((ring, ring[:1]))
    slope = np.sin(np.radians(CLEARANCE_ANGLE_DEG))
    lo, hi = ring.min(axis=0) - CLEARANCE_M, ring.max(axis=0) + CLEARANCE_M
    for lane in ends:
        pts, s = geo.resample(lane, CLEARANCE_STEP_M)
        keep = (s > 1e-6) & np.all((pts >= lo) & (pts <= hi), axis=1)  # farther points are clear anyway
        pts, s = pts[keep], s[keep]
        if not len(pts):
            continue
        if geo.points_in_polygon(pts, ring).any():
            return False
        if np.any(geo.point_segment_distances(pts, closed) < np.minimum(CLEARANCE_M, s * slope) - 1e-9):
            return False
    return True


def _tips(ends: list[np.ndarray]) -> np.ndarray:
    return np.unique(np.array([e[0] for e in ends]), axis=0)


def _angle_ring(ends: list[np.ndarray]) -> np.ndarray | None:
    pts = _tips(ends)
    if len(pts) < 3:
        return None
    centre = pts.mean(axis=0)
    ring = pts[np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))]
    return ring if geo.polygon_area(ring) >= MIN_NODE_AREA_M2 else None


def _star(ends: list[np.ndarray]) -> np.ndarray | None:
    pts = _tips(ends)
    centre = pts.mean(axis=0)
    if len(pts) == 1:  # beside the end, away from the lanes' own direction
        d = ends[0][1] - ends[0][0]
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        centre = pts[0] + STAR_OFFSET_M * np.array([-d[1], d[0]])
    reach = np.linalg.norm(pts - centre, axis=1)
    if reach.min() < 1e-3:
        return None
    inner = min(STAR_INNER_M, 0.25 * float(reach.min()))
    angles = np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0])
    order = np.argsort(angles)
    ring = []
    for k, i in enumerate(order):
        a0 = angles[i]
        a1 = angles[order[(k + 1) % len(order)]]
        gap = (a1 - a0) % (2.0 * np.pi) or 2.0 * np.pi
        ring.append(pts[i])
        ring.extend(centre + inner * np.array([np.cos(a0 + f * gap), np.sin(a0 + f * gap)]) for f in (1 / 3, 2 / 3))
    return np.array(ring)


def _clear_triangle(ends: list[np.ndarray]) -> np.ndarray | None:
    """A small triangle near the lane ends' centroid that no lane, prolonged, meets: netconvert leaves them as
    they are. It keeps :data:`CLEARANCE_M` from every prolonged lane, and lies at least
    :data:`CLEARANCE_ANGLE_DEG` off the prolongation as seen from the lane's end (netconvert's prolongation of a
    short end segment was seen to run 1.5 degrees off the written one and reach a triangle 0.13 m from it)."""
    centre = _tips(ends).mean(axis=0)
    lines = [geo.extended(e, NETCONVERT_EXTRAPOLATION_M) for e in ends]
    corners = TRIANGLE_M * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.866]])
    for radius in (0.0, 0.1, 0.3, 0.6, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0):
        for angle in np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False):
            ring = centre + radius * np.array([np.cos(angle), np.sin(angle)]) + corners
            if all(geo.crossings(line, ring).size == 0 for line in lines) and all(
                geo.point_segment_distances(ring, line).min() >= CLEARANCE_M for line in lines
            ) and all(_off_prolongation(ring, e) for e in ends):
                return ring
    return None


def _off_prolongation(ring: np.ndarray, lane: np.ndarray) -> bool:
    """Whether every point of ``ring`` ahead of the end ``lane[0]`` lies at least :data:`CLEARANCE_ANGLE_DEG`
    off the lane's prolongation, seen from that end (``lane`` oriented away from the node)."""
    ahead = lane[0] - lane[1]
    ahead = ahead / max(float(np.linalg.norm(ahead)), 1e-12)
    rel = ring - lane[0]
    along = rel @ ahead
    across = np.abs(rel[:, 0] * ahead[1] - rel[:, 1] * ahead[0])
    return bool(np.all((along <= 0.0) | (across >= along * np.tan(np.radians(CLEARANCE_ANGLE_DEG)))))
