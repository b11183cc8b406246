"""Right of way at the junction nodes of a converted topology (the rule is in :mod:`hctrl_sumo.maps.convert`)."""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING

from hctrl_sumo.maps.lanelet_map import LaneletMap
from hctrl_sumo.maps.sumo_nodes import Node

if TYPE_CHECKING:  # the topology module calls this one
    from hctrl_sumo.maps.sumo_topology import Connection, Edge


def right_of_way(
    lmap: LaneletMap, nodes: dict[str, Node], edges: dict[str, Edge], connections: list[Connection], conflicts
) -> list[tuple[Connection, Connection]]:
    """Set edge priorities and return (prohibitor, prohibited) connection pairs (rule in convert.py's docstring).

    At a junction node a ``right_of_way`` element applies where it names lanelets on (or upstream, through plain
    nodes, of) the ways through it. An incoming edge whose lanelets are named more often as right of way than as
    yield gets priority ``n_lanes + 3``, one named more often as yield gets 1, the others ``1 + n_lanes``; and
    each way through a yield lanelet must wait for each conflicting way through a right-of-way lanelet.
    """

    def upstream(eid: str, depth: int = 0) -> set[int]:
        edge = edges[eid]
        lanelets = {p.lanelet for p in edge.lanes}
        start = nodes[edge.from_node]
        if not start.junction and depth < 6:
            for up in start.incoming:
                lanelets |= upstream(up, depth + 1)
        return lanelets

    rules = []
    for reg in {r.id: r for ll in lmap.lanelet_map.laneletLayer for r in ll.regulatoryElements}.values():
        if hasattr(reg, "rightOfWayLanelets"):
            rules.append((reg.id, {x.id for x in reg.rightOfWayLanelets()}, {x.id for x in reg.yieldLanelets()}))
    ups = {eid: upstream(eid) for eid in edges}
    by_node: dict[str, list[Connection]] = defaultdict(list)
    for c in connections:
        by_node[edges[c.from_edge].to_node].append(c)

    def conflict(a: Connection, b: Connection) -> bool:
        if a.from_edge == b.from_edge:
            return False
        if (a.to_edge, a.to_lane) == (b.to_edge, b.to_lane) or set(a.via_lanelets) & set(b.via_lanelets):
            return True
        return any((x, y) in conflicts for x in a.via_lanelets for y in b.via_lanelets)

    rows: dict[str, int] = defaultdict(int)
    yields: dict[str, int] = defaultdict(int)
    pairs: set[tuple[int, int]] = set()
    applied: set[int] = set()
    for node_id, cons in by_node.items():
        if not nodes[node_id].junction:
            continue
        named = [set(c.lanelets) | ups[c.from_edge] for c in cons]
        for reg_id, row, yld in rules:
            r_idx = [i for i, ls in enumerate(named) if ls & row]
            y_idx = [i for i, ls in enumerate(named) if ls & yld and not ls & row]
            if not r_idx or not y_idx:
                continue
            applied.add(reg_id)
            for i in r_idx:
                rows[cons[i].from_edge] += 1
            for j in y_idx:
                yields[cons[j].from_edge] += 1
                pairs.update((id(cons[i]), id(cons[j])) for i in r_idx if conflict(cons[i], cons[j]))
    for eid, edge in edges.items():
        n = len(edge.lanes)
        edge.priority = n + 3 if rows[eid] > yields[eid] else (1 if yields[eid] > rows[eid] else 1 + n)
    # Contradicting elements (each way waiting for the other) would deadlock the junction: leave such pairs out.
    kept = [
        (c, d) for c in connections for d in connections if (id(c), id(d)) in pairs and (id(d), id(c)) not in pairs
    ]
    return kept, applied
