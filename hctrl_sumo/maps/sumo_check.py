"""Read a converted SUMO network back and measure it against the Lanelet2 map it came from."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sumolib

from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.sumo_topology import Topology

#: Spacing of the points at which centrelines and lane shapes are compared, metres.
CHECK_STEP_M = 0.25


@dataclass(frozen=True)
class NetCheck:
    """What the written network holds, measured against the topology it was built from.

    :param lanes: lanelet id -> SUMO lane ids carrying it (edge lanes and internal lanes).
    :param transitions: (lanelet, successor) pairs that are driven from one into the other in SUMO.
    :param max_deviation_m: largest distance between a lanelet centreline and its SUMO lanes (both directions).
    :param deviation_by_lanelet: the same per lanelet, metres.
    """

    lanes: dict[int, list[str]]
    transitions: set[tuple[int, int]]
    max_deviation_m: float
    deviation_by_lanelet: dict[int, float]


def _net_connections(net_path: Path) -> dict[tuple[str, int, str, int], list[str]]:
    """(from edge, from lane, to edge, to lane) of each normal-lane connection -> its chain of internal lanes."""
    via: dict[tuple[str, int, str], str] = {}
    normal: dict[tuple[str, int, str, int], str] = {}
    for _event, el in ET.iterparse(net_path):
        if el.tag != "connection":
            continue
        frm, to = el.get("from"), el.get("to")
        key = (frm, int(el.get("fromLane")), to)
        if frm.startswith(":"):
            if el.get("via"):
                via[key] = el.get("via")
        elif not to.startswith(":"):
            normal[(frm, int(el.get("fromLane")), to, int(el.get("toLane")))] = el.get("via") or ""
        el.clear()
    out: dict[tuple[str, int, str, int], list[str]] = {}
    for key, first in normal.items():
        chain, lane = [], first
        while lane and len(chain) < 64:
            chain.append(lane)
            edge, idx = lane.rsplit("_", 1)
            lane = via.get((edge, int(idx), key[2]), "")
        out[key] = chain
    return out


def check_net(topo: Topology, net_path: Path) -> NetCheck:
    """Map every lanelet to the SUMO lanes of ``net_path`` and measure how far their shapes are apart.

    :param topo: the topology the network was built from.
    :param net_path: the ``.net.xml`` written by netconvert.
    """
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    lanes: dict[int, list[str]] = defaultdict(list)
    for plist in topo.pieces.values():
        for p in plist:
            if not p.junction and net.hasEdge(p.edge):
                lanes[p.lanelet].append(f"{p.edge}_{p.lane}")
    chains = _net_connections(net_path)
    transitions: set[tuple[int, int]] = set()
    for c in topo.connections:
        chain = chains.get((c.from_edge, c.from_lane, c.to_edge, c.to_lane))
        if chain is None:
            continue
        transitions.update(zip(c.lanelets[:-1], c.lanelets[1:], strict=True))
        for lid in c.via_lanelets:
            lanes[lid].extend(x for x in chain if x not in lanes[lid])

    shapes = {
        lid: [np.asarray(net.getLane(x).getShape(), dtype=float)[:, :2] for x in ids] for lid, ids in lanes.items()
    }
    carried_by: dict[str, list[int]] = defaultdict(list)
    for lid, ids in lanes.items():
        for x in ids:
            carried_by[x].append(lid)
    deviation: dict[int, float] = {}
    for lid, g in topo.lanelets.items():
        if lid not in shapes:
            deviation[lid] = float("inf")
            continue
        pts, _ = geo.resample(g.centerline, CHECK_STEP_M)
        forward = np.min([geo.point_segment_distances(pts, s) for s in shapes[lid]], axis=0)
        deviation[lid] = float(forward.max())
    # Backwards: every lane point must lie on the centreline of some lanelet it carries.
    for lane_id, lids in carried_by.items():
        shape = np.asarray(net.getLane(lane_id).getShape(), dtype=float)[:, :2]
        pts, _ = geo.resample(shape, CHECK_STEP_M)
        back = np.min([geo.point_segment_distances(pts, topo.lanelets[lid].centerline) for lid in lids], axis=0)
        worst = float(back.max())
        for lid in lids:
            deviation[lid] = max(deviation[lid], worst)
    return NetCheck(
        lanes={lid: lanes.get(lid, []) for lid in topo.lanelets},
        transitions=transitions,
        max_deviation_m=max(deviation.values()) if deviation else 0.0,
        deviation_by_lanelet=deviation,
    )
