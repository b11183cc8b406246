"""From a Lanelet2 map to a SUMO topology: pieces of lanelets, junction areas, nodes, edges and connections.

Each lanelet is cut along its centreline into *pieces*. A piece is a *junction piece* where the lanelet
overlaps a lanelet it conflicts with (lanelet2's ``RoutingGraph.conflicting``: crossing, merging or diverging,
not its side neighbours); the rest are *road pieces*. Junction pieces that overlap each other or follow each
other form one junction area, which becomes one SUMO node; its junction pieces become the internal lanes of
the connections through it (the connection ``shape`` is the lanelets' centreline). Road pieces become
lanes of SUMO edges; road pieces of side-by-side lanelets that start and end at the same nodes become the
lanes of one edge (index 0 rightmost, as SUMO counts).

The thresholds below are properties of the method, the same for every map.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass, field

import numpy as np

from hctrl_sumo.errors import MapError
from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.lanelet_map import LaneletMap
from hctrl_sumo.maps.sumo_nodes import Node
from hctrl_sumo.maps.sumo_right_of_way import right_of_way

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


@dataclass
class Edge:
    id: str
    from_node: str
    to_node: str
    lanes: list[Piece]
    speed: float
    priority: int = 1


@dataclass
class Connection:
    from_edge: str
    from_lane: int
    to_edge: str
    to_lane: int
    shape: np.ndarray
    lanelets: list[int]
    via_lanelets: list[int]


@dataclass
class Topology:
    lanelets: dict[int, LaneletGeometry]
    pieces: dict[int, list[Piece]]
    nodes: dict[str, Node]
    edges: dict[str, Edge]
    connections: list[Connection]
    duplicate_connections: int
    prohibitions: list[tuple[Connection, Connection]]


class _UnionFind:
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


def _xy(linestring) -> np.ndarray:
    return np.array([[p.x, p.y] for p in linestring], dtype=float)


def _lanelet_geometries(lmap: LaneletMap) -> dict[int, LaneletGeometry]:
    graph = lmap.routing_graph
    out: dict[int, LaneletGeometry] = {}
    for ll in sorted(lmap.lanelet_map.laneletLayer, key=lambda x: x.id):
        centre = _xy(ll.centerline)
        left, right = _xy(ll.leftBound), _xy(ll.rightBound)
        rights = [n.id for n in (graph.right(ll), graph.adjacentRight(ll)) if n is not None]
        lefts = [n.id for n in (graph.left(ll), graph.adjacentLeft(ll)) if n is not None]
        samples, sample_s = geo.resample(centre, SAMPLE_STEP_M)
        half = 0.5 * (geo.point_segment_distances(samples, left) + geo.point_segment_distances(samples, right))
        out[ll.id] = LaneletGeometry(
            id=ll.id,
            centerline=centre,
            left=left,
            right=right,
            length=float(geo.arc_lengths(centre)[-1]),
            speed=lmap.speed_limit(ll),
            successors=sorted(s.id for s in graph.following(ll, False)),
            predecessors=sorted(p.id for p in graph.previous(ll, False)),
            right_neighbours=rights,
            left_neighbours=lefts,
            vehicles=bool(lmap.traffic_rules.canPass(ll)),
            samples=samples,
            sample_s=sample_s,
            half_width=half,
        )
    return out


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


def _assign_nodes(geoms: dict[int, LaneletGeometry], pieces: dict[int, list[Piece]], conflicts) -> _UnionFind:
    """Union-find over node keys: ('J', piece key) for junction pieces, ('S'|'E', lanelet) for lanelet ends."""
    uf = _UnionFind()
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

    def degenerate(trial: _UnionFind) -> bool:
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
                trial = _UnionFind()
                trial.parent = dict(uf.parent)
                trial.union((end, lid), (end, nb))
                if not degenerate(trial):
                    uf.parent = trial.parent
    return uf


def _fold_self_loops(
    geoms: dict[int, LaneletGeometry], junction: dict[int, list[tuple[float, float]]], conflicts
) -> tuple[dict[int, list[Piece]] | None, _UnionFind | int]:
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


def _lane_order(group: list[Piece], geoms: dict[int, LaneletGeometry]) -> list[list[Piece]]:
    """Split pieces sharing both end nodes into edges, each a chain of side-by-side lanes, rightmost first."""
    by_lanelet = {p.lanelet: p for p in group}
    left_of: dict[int, int] = {}
    has_right: set[int] = set()
    for p in group:
        for nb in geoms[p.lanelet].left_neighbours:
            if nb in by_lanelet and nb not in has_right and p.lanelet not in left_of:
                left_of[p.lanelet] = nb
                has_right.add(nb)
    chains = []
    seen: set[int] = set()
    for p in sorted(group, key=lambda q: q.lanelet):
        if p.lanelet in has_right or p.lanelet in seen:
            continue
        chain, cur = [], p.lanelet
        while cur is not None and cur not in seen:
            seen.add(cur)
            chain.append(by_lanelet[cur])
            cur = left_of.get(cur)
        chains.append(chain)
    for p in group:  # pieces caught in a neighbour cycle become edges of their own
        if p.lanelet not in seen:
            chains.append([p])
    return chains


def _piece_name(p: Piece, pieces: dict[int, list[Piece]]) -> str:
    return str(p.lanelet) if len(pieces[p.lanelet]) == 1 else f"{p.lanelet}#{p.index}"


def build_topology(lmap: LaneletMap) -> Topology:
    """Cut the map's lanelets into junction and road pieces and derive SUMO nodes, edges and connections.

    :param lmap: the loaded map.
    :returns: the topology, with every road piece assigned to an edge lane.
    """
    geoms = _lanelet_geometries(lmap)
    conflicts = _conflict_intervals(lmap, geoms)
    raw: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for (a, _b), ivs in conflicts.items():
        raw[a].extend(ivs)
    junction = {lid: _junction_intervals(g, raw[lid]) for lid, g in geoms.items()}
    pieces, uf = _fold_self_loops(geoms, junction, conflicts)
    if pieces is None:
        raise MapError(f"{lmap.path}: lanelet {uf} has a centreline of zero length (its points coincide)")

    roots: dict = {}
    members: dict = defaultdict(list)
    for key in list(uf.parent):
        members[uf.find(key)].append(key)
    nodes: dict[str, Node] = {}
    for root in sorted(members, key=lambda r: str(sorted(map(str, members[r]))[0])):
        is_junction = any(k[0] == "J" for k in members[root])
        node_id = f"{'j' if is_junction else 'n'}{len(nodes)}"
        roots[root] = node_id
        nodes[node_id] = Node(node_id, 0.0, 0.0, is_junction)

    def node_of(key) -> str:
        return roots[uf.find(key)]

    # Node positions: centroid of junction-piece centrelines, else mean of the road-piece ends meeting there.
    points: dict[str, list[np.ndarray]] = defaultdict(list)
    for plist in pieces.values():
        for p in plist:
            if p.junction:
                points[node_of(p.start_key)].append(p.centerline)
    for plist in pieces.values():
        for p in plist:
            if not p.junction:
                for key, pt in ((p.start_key, p.centerline[0]), (p.end_key, p.centerline[-1])):
                    if not nodes[node_of(key)].junction:
                        points[node_of(key)].append(pt[None, :])
    for nid, pts in points.items():
        xy = np.vstack(pts).mean(axis=0)
        nodes[nid].x, nodes[nid].y = float(xy[0]), float(xy[1])

    groups: dict[tuple[str, str], list[Piece]] = defaultdict(list)
    for plist in pieces.values():
        for p in plist:
            if not p.junction:
                groups[(node_of(p.start_key), node_of(p.end_key))].append(p)
    edges: dict[str, Edge] = {}
    for (a, b), group in sorted(groups.items(), key=lambda kv: min(p.lanelet for p in kv[1])):
        for chain in _lane_order(group, geoms):
            eid = "+".join(_piece_name(p, pieces) for p in chain)
            for i, p in enumerate(chain):
                p.edge, p.lane = eid, i
            speed = max(geoms[p.lanelet].speed for p in chain)
            edges[eid] = Edge(eid, a, b, chain, speed)
            nodes[a].outgoing.append(eid)
            nodes[b].incoming.append(eid)

    for edge in edges.values():
        for p in edge.lanes:
            nodes[edge.from_node].ends.append(p.centerline)
            nodes[edge.to_node].ends.append(p.centerline[::-1])
    connections, duplicates = _connections(geoms, pieces)
    prohibitions = right_of_way(lmap, nodes, edges, connections, conflicts)
    return Topology(geoms, pieces, nodes, edges, connections, duplicates, prohibitions)


def _connections(geoms: dict[int, LaneletGeometry], pieces: dict[int, list[Piece]]) -> tuple[list[Connection], int]:
    """Every way from a road piece through junction pieces (possibly none) to the next road piece."""

    def following(p: Piece) -> list[Piece]:
        plist = pieces[p.lanelet]
        if p.index + 1 < len(plist):
            return [plist[p.index + 1]]
        return [pieces[s][0] for s in geoms[p.lanelet].successors]

    out: list[Connection] = []
    seen: set[tuple[str, int, str, int]] = set()
    duplicates = 0
    for lid in sorted(pieces):
        for start in pieces[lid]:
            if start.junction:
                continue
            # Breadth first, so that of several ways between the same two lanes the shortest is kept.
            queue = deque((nxt, [nxt]) for nxt in following(start))
            while queue:
                cur, path = queue.popleft()
                if cur.junction:
                    queue.extend((n, path + [n]) for n in following(cur) if n not in path)
                    continue
                key = (start.edge, start.lane, cur.edge, cur.lane)
                if key in seen:
                    duplicates += 1
                    continue
                seen.add(key)
                inner = [p.centerline for p in path[:-1]]
                shape = np.vstack([start.centerline[-1:], *inner, cur.centerline[:1]])
                keep = np.concatenate(([True], np.linalg.norm(np.diff(shape, axis=0), axis=1) > 1e-3))
                lanelets = [start.lanelet]
                for p in path:
                    if p.lanelet != lanelets[-1]:
                        lanelets.append(p.lanelet)
                via = sorted({p.lanelet for p in path[:-1]})
                out.append(Connection(start.edge, start.lane, cur.edge, cur.lane, shape[keep], lanelets, via))
    return out, duplicates
