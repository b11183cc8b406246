"""Stops at the junctions of a converted topology: all-way stops, stop signs and stop lines (``ref_line``).

Each yield lanelet of an element (every lanelet of an ``all_way_stop``) has a *stop point*: where one of the
element's ``ref_line`` members meets (within :data:`STOP_LINE_TOLERANCE_M`) the lanelet's centreline, else a
successor's, else a predecessor's (maps draw the line on either side of the lanelet's end); without one, where the
lanelet enters its first junction area, else its end. Its *approach* is the SUMO lane that enters a junction node
on the way through the stop point: the lane that carries it, or the lane after it across one plain node; or, where
the stop point lies inside a junction area, the lanes that enter that area on the way to it.

- A stop point on its approach lane more than :data:`STOP_LINE_TOLERANCE_M` before the lane's end becomes the
  lane's ``stopOffset`` (SUMO's vehicles stop there, not at the junction's border), and where that is farther
  back than :data:`SUMO_VISIBILITY_M` the lane's connections see their foes from there. One inside the junction area
  farther than that from its border cannot be reached by SUMO's stop position and is named as ignored, as is one
  upstream of the approach lane.
- A junction node that an ``all_way_stop``'s lanelets enter is an ``allway_stop`` node: every approach stops,
  also one that the element does not name (maps leave out a turning lane now and then). One that only stop
  approaches (a ``right_of_way`` whose sign reads as STOP) and no approach of a plain yield element enter is a
  ``priority_stop`` node: its minor links are stop links. SUMO sets stop links per node, so where stop and yield
  approaches meet at one node it keeps yielding links and the stop element is named as ignored.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sumolib

from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.regulatory import Element, Tally
from hctrl_sumo.maps.sumo_junctions import LaneletGeometry, Piece
from hctrl_sumo.maps.sumo_nodes import Node

if TYPE_CHECKING:  # the topology module calls this one
    from hctrl_sumo.maps.sumo_topology import Edge

#: A stop point this close to its approach lane's end is at the end; also the accuracy of a moved stop position, m.
STOP_LINE_TOLERANCE_M = 0.3
#: How far before a junction SUMO's vehicles see its foes unless a connection says otherwise (its ``visibility``),
#: metres; a vehicle stops for a stop link no farther back than that, so a stop line farther back widens it.
SUMO_VISIBILITY_M = 4.5
#: A widened visibility reaches this far past its stop line, metres.
VISIBILITY_MARGIN_M = 0.5
#: Spacing of the centreline points searched for a stop line, metres.
_SEARCH_STEP_M = 0.05
#: A moved stop position keeps this far from its lane's start (SUMO measures a stop from the lane's end), metres.
_LANE_START_MARGIN_M = 0.1

_IGNORED_SUBTYPES = {
    "traffic_light": "the map gives no signal programme: its junction keeps the map's right of way",
}


@dataclass(frozen=True)
class StopLine:
    """A stop line placed in the network: its ``ref_line`` id, the SUMO lane that stops at it and the point."""

    line: int
    lane: str
    xy: tuple[float, float]


@dataclass
class StopControl:
    """What the stops add to the plain XML and the report.

    :param node_types: junction node id -> ``allway_stop`` or ``priority_stop``.
    :param stop_offsets: (edge, lane index) -> SUMO ``stopOffset``, metres.
    :param stop_lines: the stop lines placed, for :func:`stop_line_deviation`.
    :param tally: read / mapped / ignored per element subtype, and ``ref_line`` for the stop lines.
    """

    node_types: dict[str, str]
    stop_offsets: dict[tuple[str, int], float]
    stop_lines: list[StopLine]
    tally: Tally

    def visibility(self, edge: str, lane: int) -> float | None:
        """The ``visibility`` of the connections from a lane whose stop line lies farther back than SUMO's
        default one (module docstring), metres; None where the default serves."""
        offset = self.stop_offsets.get((edge, lane), 0.0)
        return offset + VISIBILITY_MARGIN_M if offset + VISIBILITY_MARGIN_M > SUMO_VISIBILITY_M else None


@dataclass(frozen=True)
class _Approach:
    node: str
    lanes: tuple[tuple[str, int], ...]
    line: int | None
    xy: tuple[float, float]
    offset: float
    why: str | None


class _Walk:
    """Pieces before and after a piece, through lanelet ends."""

    def __init__(self, geoms: dict[int, LaneletGeometry], pieces: dict[int, list[Piece]]) -> None:
        self.geoms, self.pieces = geoms, pieces

    def after(self, p: Piece) -> list[Piece]:
        plist = self.pieces[p.lanelet]
        if p.index + 1 < len(plist):
            return [plist[p.index + 1]]
        return [self.pieces[s][0] for s in self.geoms[p.lanelet].successors if self.pieces.get(s)]

    def before(self, p: Piece) -> list[Piece]:
        if p.index > 0:
            return [self.pieces[p.lanelet][p.index - 1]]
        return [self.pieces[q][-1] for q in self.geoms[p.lanelet].predecessors if self.pieces.get(q)]


def _stop_point(geoms: dict[int, LaneletGeometry], el: Element, lid: int) -> tuple[int, float, np.ndarray, int] | None:
    """(lanelet, arc length, point, ref_line id) where a stop line of ``el`` meets the way through ``lid``."""
    g = geoms[lid]
    for cand in [lid, *g.successors, *g.predecessors]:
        pts, s = geo.resample(geoms[cand].centerline, _SEARCH_STEP_M)
        best = None
        for line_id, line in el.stop_lines:
            d = geo.point_segment_distances(pts, line)
            i = int(np.argmin(d))
            if d[i] <= STOP_LINE_TOLERANCE_M and (best is None or d[i] < best[0]):
                best = (d[i], cand, float(s[i]), pts[i], line_id)
        if best is not None:
            return best[1:]
    return None


def _approach(walk: _Walk, edges: dict[str, Edge], nodes: dict[str, Node], piece_node: dict[tuple[int, int], str],
              el: Element, lid: int) -> _Approach | str:
    """The approach of yield lanelet ``lid`` of ``el`` (module docstring), or why it has none."""
    found = _stop_point(walk.geoms, el, lid)
    if found is None:
        first = next((p for p in walk.pieces[lid] if p.junction), None)
        cand, s, line = lid, (first.s0 if first else walk.geoms[lid].length), None
        xy = geo.interpolate(walk.geoms[lid].centerline, geo.arc_lengths(walk.geoms[lid].centerline), np.array([s]))[0]
    else:
        cand, s, xy, line = found
    at = [p for p in walk.pieces[cand] if p.s0 - 1e-6 <= s <= p.s1 + 1e-6]
    piece = next((p for p in at if not p.junction), at[0])
    point = (float(xy[0]), float(xy[1]))
    if piece.junction:
        node, inside, lanes, frontier = piece_node[piece.key], s - piece.s0, [], [piece]
        while frontier:
            p = frontier.pop()
            for q in walk.before(p):
                if not q.junction:
                    lanes.append((q.edge, q.lane))
                elif piece_node[q.key] == node and q.key != piece.key and len(lanes) + len(frontier) < 16:
                    frontier.append(q)
        if not lanes:
            return f"lanelet {lid} enters junction {node} with no lane before it"
        why = None
        if inside > STOP_LINE_TOLERANCE_M and line is not None:
            why = f"lies {inside:.1f} m inside junction {node} on lanelet {cand}: SUMO stops at the junction's border"
        return _Approach(node, tuple(sorted(set(lanes))), line, point, 0.0, why)
    dist, why = piece.s1 - s, None
    for _hop in range(3):
        edge = edges[piece.edge]
        if nodes[edge.to_node].junction:
            offset = dist if dist > STOP_LINE_TOLERANCE_M else 0.0
            offset = min(offset, piece.s1 - piece.s0 - _LANE_START_MARGIN_M)
            return _Approach(edge.to_node, ((piece.edge, piece.lane),), line, point, max(offset, 0.0), why)
        nexts = [q for q in walk.after(piece) if not q.junction]
        if len(nexts) != 1:
            return f"lanelet {lid} reaches no junction: node {edge.to_node} ends it"
        if dist > STOP_LINE_TOLERANCE_M and why is None and line is not None:
            why = f"lies {dist:.1f} m before node {edge.to_node}, upstream of the lane that enters the junction"
        piece = nexts[0]
        dist = (piece.s1 - piece.s0) if why is None and line is not None else 0.0
    return f"lanelet {lid} reaches no junction within 3 lanes"


def stop_control(elements: list[Element], geoms: dict[int, LaneletGeometry], pieces: dict[int, list[Piece]],
                 nodes: dict[str, Node], edges: dict[str, Edge], piece_node: dict[tuple[int, int], str], yields_applied: set[int]) -> StopControl:
    """Node types, stop offsets and the tally of every element (module docstring).

    :param yields_applied: ids of the ``right_of_way`` elements whose rule applies at some junction node.
    """
    walk, tally = _Walk(geoms, pieces), Tally()
    approaches: dict[int, list[_Approach]] = {}
    reasons: dict[int, str] = {}
    for el in elements:
        if el.kind not in ("yield", "stop", "all_way_stop"):
            continue
        found = [_approach(walk, edges, nodes, piece_node, el, lid) for lid in el.lanelets if lid in geoms]
        approaches[el.id] = [a for a in found if isinstance(a, _Approach)]
        missing = [a for a in found if isinstance(a, str)]
        if missing or not found:
            reasons[el.id] = missing[0] if missing else "names no lanelet of the map"
    by_node: dict[str, dict[str, set]] = defaultdict(lambda: defaultdict(set))
    kinds = {el.id: el.kind for el in elements}
    for eid, aps in approaches.items():
        for a in aps:
            by_node[a.node][kinds[eid]].update(a.lanes)
            by_node[a.node]["elements"].add(eid)
    node_types: dict[str, str] = {}
    for node, got in sorted(by_node.items()):
        stops = got["stop"] | got["all_way_stop"]
        if not stops:
            continue
        plain = got["yield"] - stops
        if plain:
            others = sorted(e for e in got["elements"] if kinds[e] == "yield")
            for e in got["elements"]:
                if kinds[e] != "yield":
                    reasons.setdefault(e, f"junction {node} also has yield approaches (elements "
                                          f"{', '.join(map(str, others))}) and SUMO sets stop links per node: "
                                          "its approaches keep yielding")
        else:
            node_types[node] = "allway_stop" if got["all_way_stop"] else "priority_stop"
    for el in elements:
        why = reasons.get(el.id)
        if el.kind in ("yield", "stop") and why is None and el.id not in yields_applied:
            why = "none of its yield lanelets' ways meets one of its right-of-way lanelets' at a junction"
        if el.kind == "speed_limit" and not el.users:
            why = "no lanelet refers to it"
        if el.kind == "other":
            why = _IGNORED_SUBTYPES.get(el.subtype, f"no SUMO counterpart for subtype {el.subtype!r}")
        tally.mark(el.subtype, el.id, why)
    offsets, placed = _stop_lines(elements, approaches, tally)
    return StopControl(node_types, offsets, placed, tally)


def _stop_lines(elements: list[Element], approaches: dict[int, list[_Approach]],
                tally: Tally) -> tuple[dict[tuple[str, int], float], list[StopLine]]:
    """Stop offsets from the approaches' stop lines, each ``ref_line`` counted once (ignored if any use fails)."""
    offsets: dict[tuple[str, int], float] = {}
    placed: list[StopLine] = []
    outcome: dict[int, str | None] = {}
    for el in elements:
        used = {a.line for a in approaches.get(el.id, [])}
        for a in approaches.get(el.id, []):
            if a.line is None:
                continue
            if a.why is None:
                for lane in a.lanes:
                    if a.offset > 0.0:
                        offsets[lane] = max(offsets.get(lane, 0.0), a.offset)
                    placed.append(StopLine(a.line, f"{lane[0]}_{lane[1]}", a.xy))
            if outcome.get(a.line) is None:
                outcome[a.line] = a.why
        for line_id, _pts in el.stop_lines:
            if line_id not in used and line_id not in outcome:
                outcome[line_id] = "meets none of the element's lanelets, their successors or predecessors"
    for line_id, why in sorted(outcome.items()):
        tally.mark("ref_line", line_id, why)
    return offsets, placed


def stop_line_deviation(net_path: Path, stop_lines: list[StopLine]) -> float:
    """Largest distance between a placed stop line's point and where SUMO's lane stops (its end less its
    ``stopOffset``) in the written network, metres; 0 without stop lines."""
    if not stop_lines:
        return 0.0
    offsets: dict[str, float] = {}
    for _event, el in ET.iterparse(net_path):
        if el.tag == "lane":
            so = el.find("stopOffset")
            if so is not None:
                offsets[el.get("id")] = float(so.get("value", "0"))
        elif el.tag == "edge":
            el.clear()
    net = sumolib.net.readNet(str(net_path))
    worst = 0.0
    for sl in stop_lines:
        lane = net.getLane(sl.lane)
        shape = np.asarray(lane.getShape(), dtype=float)[:, :2]
        s = geo.arc_lengths(shape)
        # SUMO places positions by the lane's length, which may differ a little from its shape's
        fraction = max(0.0, 1.0 - offsets.get(sl.lane, 0.0) / max(lane.getLength(), 1e-9))
        point = geo.interpolate(shape, s, np.array([fraction * s[-1]]))[0]
        worst = max(worst, float(np.linalg.norm(point - np.asarray(sl.xy))))
    return worst
