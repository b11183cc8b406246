"""From a Lanelet2 map to a SUMO topology: pieces of lanelets, junction areas, nodes, edges and connections.

Each lanelet is cut along its centreline into *pieces*. A piece is a *junction piece* where the lanelet
overlaps a lanelet it conflicts with (lanelet2's ``RoutingGraph.conflicting``: crossing, merging or diverging,
not its side neighbours); the rest are *road pieces*. Junction pieces that overlap each other or follow each
other form one junction area, which becomes one SUMO node; its junction pieces become the internal lanes of
the connections through it (the connection ``shape`` is the lanelets' centreline). Road pieces become
lanes of SUMO edges; road pieces of side-by-side lanelets that start and end at the same nodes become the
lanes of one edge (index 0 rightmost, as SUMO counts). The cutting into pieces and the grouping into nodes are
:mod:`hctrl_sumo.maps.sumo_junctions`; this module measures the lanelets and builds edges and connections.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

from hctrl_sumo.errors import MapError
from hctrl_sumo.maps import sumo_geometry as geo
from hctrl_sumo.maps.lanelet_map import LaneletMap
from hctrl_sumo.maps.regulatory import read_elements
from hctrl_sumo.maps.sumo_junctions import SAMPLE_STEP_M, LaneletGeometry, Piece, pieces_and_nodes
from hctrl_sumo.maps.sumo_nodes import Node
from hctrl_sumo.maps.sumo_right_of_way import right_of_way
from hctrl_sumo.maps.sumo_stops import StopControl, stop_control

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
    stops: StopControl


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
    pieces, uf, conflicts = pieces_and_nodes(lmap, geoms)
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
    prohibitions, applied = right_of_way(lmap, nodes, edges, connections, conflicts)
    piece_node = {p.key: node_of(p.start_key) for plist in pieces.values() for p in plist if p.junction}
    stops = stop_control(read_elements(lmap), geoms, pieces, nodes, edges, piece_node, applied)
    return Topology(geoms, pieces, nodes, edges, connections, duplicates, prohibitions, stops)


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
