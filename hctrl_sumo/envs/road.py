"""A highway-env road network built from a converted SUMO network.

Every SUMO lane (normal and internal) becomes a highway-env ``PolyLane`` whose centre is the SUMO lane shape
and whose boundaries are that shape offset by half the lane width, so highway-env's observation types and its
``EnvViewer`` work on the real map unchanged. A lane whose centre or either boundary is shorter than highway-env's
spline sampling distance (1 m; real maps have internal lanes of 0.1 m) cannot be a ``PolyLane``: it becomes a
``StraightLane`` from its first to its last point, so no lane of the network is ever dropped. Lanes are keyed ``(from_node, to_node, index)`` as highway-env
expects; internal lanes use their junction id for both ends.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sumolib
from highway_env.road.lane import AbstractLane, LineType, PolyLane, StraightLane
from highway_env.road.road import RoadNetwork


def offset_polyline(xy: np.ndarray, offset: float) -> np.ndarray:
    """Shift polyline ``xy`` (N, 2) sideways by ``offset`` metres (positive to the left of travel)."""
    d = np.gradient(xy, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    n[n == 0] = 1.0
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / n
    return xy + offset * normal


# LinearSpline2D's default curve_sample_distance: a spline shorter than this raises in highway-env
SPLINE_SAMPLE_DISTANCE = 1.0


def polyline_length(xy: np.ndarray) -> float:
    """Length of polyline ``xy`` (N, 2) [m]."""
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def lane_from_shape(xy: np.ndarray, width: float, line_types: tuple[LineType, LineType],
                    speed_limit: float) -> AbstractLane:
    """The highway-env lane of a SUMO lane shape ``xy`` (N >= 2 distinct points, map x/y).

    :param xy: the lane's centreline [m], consecutive points distinct.
    :param width: the lane's width [m].
    :param line_types: highway-env line types of the lane's left and right boundary.
    :param speed_limit: the lane's speed limit [m/s].
    """
    half = 0.5 * width
    left, right = offset_polyline(xy, half), offset_polyline(xy, -half)
    if min(polyline_length(xy), polyline_length(left), polyline_length(right)) >= SPLINE_SAMPLE_DISTANCE:
        return PolyLane([tuple(p) for p in xy], [tuple(p) for p in left], [tuple(p) for p in right],
                        line_types=line_types, speed_limit=speed_limit)
    return StraightLane(xy[0], xy[-1], width=width, line_types=line_types, speed_limit=speed_limit)


def _dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-3])
    return xy[keep]


def _heading_through(lane: sumolib.net.lane.Lane) -> np.ndarray:
    """Unit direction of travel at a lane without extent, from the lane that enters it or the one it leaves to."""
    neighbours = [(np.asarray(n.getShape(), dtype=float)[-2:]) for n in lane.getIncoming()]
    neighbours += [(np.asarray(n.getShape(), dtype=float)[:2]) for n in lane.getOutgoingLanes()]
    for ends in neighbours:
        d = ends[-1] - ends[0]
        n = float(np.linalg.norm(d))
        if n > 1e-6:
            return d / n
    return np.array([1.0, 0.0])


def lane_centreline(lane: sumolib.net.lane.Lane) -> np.ndarray:
    """The lane's shape without repeated points; a lane of a single point (SUMO writes these, 0.1 m long, where
    two edges meet end to end) becomes a segment of the lane's length along the direction of travel there."""
    xy = _dedupe(np.asarray(lane.getShape(), dtype=float))
    if len(xy) >= 2:
        return xy
    return np.vstack([xy[0], xy[0] + max(lane.getLength(), 0.1) * _heading_through(lane)])


def road_network_from_net(net_xml: str | Path) -> RoadNetwork:
    """Read ``net_xml`` with sumolib and return a highway-env :class:`RoadNetwork` of its lanes.

    :param net_xml: a SUMO ``.net.xml`` (coordinates are used as they are: no offset is applied).
    """
    net = sumolib.net.readNet(str(net_xml), withInternal=True)
    network = RoadNetwork()
    for edge in net.getEdges(withInternal=True):
        if edge.getFunction() not in ("", "internal"):
            continue
        internal = edge.getFunction() == "internal"
        if internal:
            start = end = f"junction:{edge.getID()}"
        else:
            start, end = edge.getFromNode().getID(), edge.getToNode().getID()
        lanes = edge.getLanes()
        for index, lane in enumerate(lanes):
            xy = lane_centreline(lane)
            if internal:
                line_types = (LineType.NONE, LineType.NONE)
            else:
                left = LineType.CONTINUOUS if index == len(lanes) - 1 else LineType.STRIPED
                right = LineType.CONTINUOUS if index == 0 else LineType.NONE
                line_types = (left, right)
            network.add_lane(start, end, lane_from_shape(xy, lane.getWidth(), line_types, lane.getSpeed()))
    return network
