"""Junction areas of a Lanelet2 map: where lanelets conflict, the pieces they are cut into, and which pieces
and lanelet ends meet at one node.

A lanelet is cut along its centreline into junction pieces (where it overlaps a lanelet it conflicts with, snapped
to its ends and joined across short gaps) and road pieces (the rest). Junction pieces that overlap each other, and
lanelet ends that follow each other, are one node (a union-find over node keys); a road piece whose two ends would
be one node is folded into that junction area (:func:`pieces_and_nodes`). :mod:`hctrl_sumo.maps.sumo_topology`
turns the result into SUMO edges and connections.

The thresholds below are properties of the method, the same for every map.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.lanelet_map import LaneletMap

#: Spacing of centreline samples used to find overlaps, metres.
SAMPLE_STEP_M = 0.5
#: A centreline sample is in conflict with another lanelet when its cross-section reaches more than this far
#: into that lanelet's area, metres (boundaries that only touch are no conflict).
OVERLAP_TOLERANCE_M = 0.3
#: A junction piece that comes closer than this to a lanelet's end is extended to it, metres.
SNAP_M = 3.0
#: Junction intervals on one lanelet closer than this are joined, metres.
JOIN_GAP_M = 4.0
#: Narrowest SUMO lane written (a lanelet that tapers to zero width still needs a drivable lane), metres.
MIN_LANE_WIDTH_M = 1.0
#: Length kept as a road piece at a lanelet with no predecessor (successor) whose start (end) is in conflict.
MIN_BORDER_ROAD_M = 1.0


@dataclass
class LaneletGeometry:
    """Projected geometry and graph relations of one lanelet."""

    id: int
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    length: float
    speed: float
    successors: list[int]
    predecessors: list[int]
    right_neighbours: list[int]
    left_neighbours: list[int]
    vehicles: bool = True
    samples: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 2)))
    sample_s: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0))
    half_width: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0))

    @property
    def polygon(self) -> np.ndarray:
        return np.vstack((self.left, self.right[::-1]))


@dataclass
class Piece:
    """A stretch [s0, s1] (metres along the centreline) of one lanelet."""

    lanelet: int
    index: int
    s0: float
    s1: float
    junction: bool
    centerline: np.ndarray
    width: float
    start_key: tuple = ()
    end_key: tuple = ()
    edge: str = ""
    lane: int = -1

    @property
    def key(self) -> tuple[int, int]:
        return (self.lanelet, self.index)


class UnionFind:
    """Disjoint sets of node keys; the smallest key of a set is its root."""

    def __init__(self) -> None:
        self.parent: dict = {}

    def find(self, x):
        self.parent.setdefault(x, x)
        while self.parent[x] != x:
            self.parent[x] = self.parent[self.parent[x]]
            x = self.parent[x]
        return x

    def union(self, a, b) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _conflict_intervals(
    lmap: LaneletMap, geoms: dict[int, LaneletGeometry]
) -> dict[tuple[int, int], list[tuple[float, float]]]:
    """For each conflicting pair (a, b): where along a's centreline a overlaps b's area."""
    out: dict[tuple[int, int], list[tuple[float, float]]] = {}
    for ll in lmap.lanelet_map.laneletLayer:
        g = geoms[ll.id]
        related = set(g.right_neighbours + g.left_neighbours + g.successors + g.predecessors)
        for other in lmap.routing_graph.conflicting(ll):
            if other.id in related or other.id not in geoms or other.id == ll.id:
                continue
            dist = geo.polygon_distances(g.samples, geoms[other.id].polygon)
            mask = dist < g.half_width - OVERLAP_TOLERANCE_M
            intervals = geo.intervals_from_mask(g.sample_s, mask)
            if intervals:
                out[(ll.id, other.id)] = intervals
    return out


def _junction_intervals(g: LaneletGeometry, raw: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Snap and join the conflict intervals of one lanelet; keep a road piece at the map's border."""
    ivs = geo.merge_intervals(raw, JOIN_GAP_M)
    snapped = []
    for a, b in ivs:
        a = 0.0 if a < SNAP_M else a
        b = g.length if g.length - b < SNAP_M else b
        if not g.predecessors:
            a = max(a, min(MIN_BORDER_ROAD_M, 0.3 * g.length))
        if not g.successors:
            b = min(b, g.length - min(MIN_BORDER_ROAD_M, 0.3 * g.length))
        if b - a > 1e-3:
            snapped.append((a, b))
    return geo.merge_intervals(snapped, 1e-6)


def _make_pieces(g: LaneletGeometry, junction: list[tuple[float, float]]) -> list[Piece]:
    bounds: list[tuple[float, float, bool]] = []
    pos = 0.0
    for a, b in junction:
        if a > pos + 1e-6:
            bounds.append((pos, a, False))
        bounds.append((a, b, True))
        pos = b
    if g.length > pos + 1e-6:
        bounds.append((pos, g.length, False))
    pieces = []
    for k, (s0, s1, is_junction) in enumerate(bounds):
        sel = (g.sample_s >= s0 - 1e-6) & (g.sample_s <= s1 + 1e-6)
        width = float(2.0 * np.mean(g.half_width[sel])) if sel.any() else float(2.0 * np.mean(g.half_width))
        width = max(width, MIN_LANE_WIDTH_M)
        pieces.append(Piece(g.id, k, s0, s1, is_junction, geo.cut(g.centerline, s0, s1), width))
    return pieces


def _piece_at(pieces: list[Piece], s: float) -> Piece | None:
    for p in pieces:
        if p.junction and p.s0 - 1e-6 <= s <= p.s1 + 1e-6:
            return p
    return None


def _assign_nodes(geoms: dict[int, LaneletGeometry], pieces: dict[int, list[Piece]], conflicts) -> UnionFind:
    """Union-find over node keys: ('J', piece key) for junction pieces, ('S'|'E', lanelet) for lanelet ends."""
    uf = UnionFind()
    for (a, b), ivs in conflicts.items():
        if (b, a) not in conflicts:
            continue
        for s0, s1 in ivs:
            pa = _piece_at(pieces[a], 0.5 * (s0 + s1))
            for t0, t1 in conflicts[(b, a)]:
                pb = _piece_at(pieces[b], 0.5 * (t0 + t1))
                if pa is not None and pb is not None:
                    uf.union(("J",) + pa.key, ("J",) + pb.key)
    for lid, plist in pieces.items():
        for k, p in enumerate(plist):
            if p.junction:
                p.start_key = p.end_key = ("J",) + p.key
            else:
                p.start_key = ("S", lid) if k == 0 else ("J",) + plist[k - 1].key
                p.end_key = ("E", lid) if k == len(plist) - 1 else ("J",) + plist[k + 1].key
        if plist[0].junction:
            uf.union(("S", lid), plist[0].start_key)
        if plist[-1].junction:
            uf.union(("E", lid), plist[-1].end_key)
        uf.find(("S", lid))
        uf.find(("E", lid))
    for lid, g in geoms.items():
        for succ in g.successors:
            uf.union(("E", lid), ("S", succ))

    def degenerate(trial: UnionFind) -> bool:
        return any(
            trial.find(p.start_key) == trial.find(p.end_key)
            for plist in pieces.values()
            for p in plist
            if not p.junction
        )

    # Side-by-side lanelets share their end nodes, so that they can become lanes of one edge.
    for lid, g in geoms.items():
        for nb in g.right_neighbours:
            for end, first in (("S", 0), ("E", -1)):
                if pieces[lid][first].junction or pieces[nb][first].junction:
                    continue
                trial = UnionFind()
                trial.parent = dict(uf.parent)
                trial.union((end, lid), (end, nb))
                if not degenerate(trial):
                    uf.parent = trial.parent
    return uf


def _fold_self_loops(
    geoms: dict[int, LaneletGeometry], junction: dict[int, list[tuple[float, float]]], conflicts
) -> tuple[dict[int, list[Piece]] | None, UnionFind | int]:
    """Pieces and nodes such that no road piece starts and ends at the same node.

    A road piece whose two ends fall into one junction area (a short stretch between a merge and a diverge of
    that area, or a lanelet that leaves the area and comes back) would be a self-looped edge, which netconvert
    drops. It becomes a junction piece of that area instead: the ways through it are connections of that one
    node, so every conflict between them stays known to SUMO's junction logic, and its centreline is part of
    their internal lanes. Folding one piece can close another loop, hence the repetition (each round turns at
    least one road piece into a junction piece, so it ends).

    :returns: (pieces, node union-find), or (None, id of a lanelet with a zero-length centreline).
    """
    while True:
        pieces = {lid: _make_pieces(g, junction[lid]) for lid, g in geoms.items()}
        empty = sorted(lid for lid, plist in pieces.items() if not plist)
        if empty:
            return None, empty[0]
        uf = _assign_nodes(geoms, pieces, conflicts)
        loops = [
            p for plist in pieces.values() for p in plist
            if not p.junction and uf.find(p.start_key) == uf.find(p.end_key)
        ]
        if not loops:
            return pieces, uf
        for p in loops:
            junction[p.lanelet] = geo.merge_intervals(junction[p.lanelet] + [(p.s0, p.s1)], 1e-6)


def pieces_and_nodes(
    lmap: LaneletMap, geoms: dict[int, LaneletGeometry]
) -> tuple[dict[int, list[Piece]] | None, UnionFind | int, dict[tuple[int, int], list[tuple[float, float]]]]:
    """Cut every lanelet into pieces and group piece and lanelet ends into nodes, no road piece on one node alone.

    :param lmap: the loaded map.
    :param geoms: its lanelets' geometries.
    :returns: (pieces by lanelet, node union-find, conflict intervals by lanelet pair); or, where a lanelet has a
        zero-length centreline, (None, that lanelet's id, the conflict intervals).
    """
    conflicts = _conflict_intervals(lmap, geoms)
    raw: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for (a, _b), ivs in conflicts.items():
        raw[a].extend(ivs)
    junction = {lid: _junction_intervals(g, raw[lid]) for lid, g in geoms.items()}
    pieces, uf = _fold_self_loops(geoms, junction, conflicts)
    return pieces, uf, conflicts
