"""A highway-env road network built from a converted SUMO network.

Every SUMO lane (normal and internal) becomes a highway-env ``PolyLane`` whose centre is the SUMO lane shape
and whose boundaries are that shape offset by half the lane width, so highway-env's observation types and its
``EnvViewer`` work on the real map unchanged. Lanes are keyed ``(from_node, to_node, index)`` as highway-env
expects; internal lanes use their junction id for both ends.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sumolib
from highway_env.road.lane import LineType, PolyLane
from highway_env.road.road import RoadNetwork


def offset_polyline(xy: np.ndarray, offset: float) -> np.ndarray:
    """Shift polyline ``xy`` (N, 2) sideways by ``offset`` metres (positive to the left of travel)."""
    d = np.gradient(xy, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    n[n == 0] = 1.0
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / n
    return xy + offset * normal


def _dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-3])
    return xy[keep]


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
            xy = _dedupe(np.asarray(lane.getShape(), dtype=float))
            if len(xy) < 2:
                continue
            half = 0.5 * lane.getWidth()
            if internal:
                line_types = (LineType.NONE, LineType.NONE)
            else:
                left = LineType.CONTINUOUS if index == len(lanes) - 1 else LineType.STRIPED
                right = LineType.CONTINUOUS if index == 0 else LineType.NONE
                line_types = (left, right)
            network.add_lane(
                start,
                end,
                PolyLane(
                    [tuple(p) for p in xy],
                    [tuple(p) for p in offset_polyline(xy, half)],
                    [tuple(p) for p in offset_polyline(xy, -half)],
                    line_types=line_types,
                    speed_limit=lane.getSpeed(),
                ),
            )
    return network
