"""Convert an INTERACTION-style Lanelet2 map into a SUMO network.

The map is read with lanelet2 (:func:`~hctrl_sumo.maps.lanelet_map.load_map`: its loader, the dataset's
``UtmProjector(Origin(0, 0))``, German vehicle rules and the routing graph built from them).

How lanelets become SUMO elements (:mod:`hctrl_sumo.maps.sumo_junctions`, :mod:`hctrl_sumo.maps.sumo_topology`):

- Where a lanelet overlaps a lanelet it conflicts with (crossing, merging, diverging), that stretch of it is a
  junction piece. Overlapping and consecutive junction pieces form a junction area, which becomes one SUMO node
  of type ``priority``; every way through it from one road piece to the next becomes a connection whose
  ``shape`` (the internal lane) is the lanelets' centreline.
- The other stretches are road pieces: SUMO edge lanes whose shapes are the lanelet centrelines and whose
  widths are the mean distance between the lanelet's boundaries. Side-by-side lanelets (lanelet2 neighbours)
  that start and end at the same nodes become lanes of one edge. Consecutive road pieces meet at plain nodes.
  A road piece whose two ends fall into one junction area (a short stretch between a merge and a diverge of it)
  becomes part of that junction: no edge starts and ends at one node, and every conflict between the ways
  through it stays within one SUMO junction.
- Node outlines pass through the ends of their lanes and keep clear of the lanes otherwise, so that netconvert
  neither cuts nor extends a lane (:mod:`hctrl_sumo.maps.sumo_nodes`).
- Edge and lane ids are made from the lanelet ids: ``30014`` is the lanelet's whole length, ``30017#1`` its
  second piece, ``30021+30014`` an edge whose lane 0 is lanelet 30021 and lane 1 is lanelet 30014.

Right of way, at each junction node. A ``right_of_way`` regulatory element applies to the ways through the node
whose lanelets (including those upstream of the incoming edge, through plain nodes) it names: each way through
one of its yield lanelets must wait for each conflicting way through one of its right-of-way lanelets (a
``<prohibition>`` in the .con.xml), and an incoming edge named more often as right of way than as yield gets
priority ``n_lanes + 3``, one named more often as yield priority 1. Without such elements (the documented rule
for maps that have none) an incoming edge's priority is ``1 + n_lanes``: the wider road has right of way, and
among equals netconvert's priority rule decides (the straightest pair of incoming and outgoing edges is the main
road; turning traffic yields to it). No traffic lights are guessed.

Stops (:mod:`hctrl_sumo.maps.regulatory`, :mod:`hctrl_sumo.maps.sumo_stops`): the junction an ``all_way_stop``'s
lanelets enter is an ``allway_stop`` node, one entered by the yield lanelets of ``right_of_way`` elements whose
sign reads as STOP a ``priority_stop`` node, and a ``ref_line`` before the end of its lane moves the lane's stop
position onto it (``stopOffset``, within :data:`~hctrl_sumo.maps.sumo_stops.STOP_LINE_TOLERANCE_M`). Every
regulatory element is counted in the report as mapped or, with the reason, ignored.

Lanelets that lanelet2's vehicle rules cannot pass (crosswalks, for instance) become lanes that allow only
pedestrians and bicycles. Bidirectional lanelets are converted in their drawn direction only.

No offset: netconvert runs with ``--offset.disable-normalization`` and no projection, so the network's x/y
are the map's projected x/y, the frame of the INTERACTION recordings.

Outputs in ``out_dir``: ``<stem>.nod.xml``, ``<stem>.edg.xml``, ``<stem>.con.xml`` (the plain input),
``<stem>.net.xml`` (netconvert of the eclipse-sumo package; its messages in ``<stem>.netconvert.log``) and
``<stem>.lanes.json`` (lanelet id -> SUMO lane ids, edge lanes first, then the internal lanes of the connections
through it). All are staged and moved into ``out_dir`` only when the conversion succeeds.

What a conversion guarantees, and its report checks on the written network: every lanelet is carried by a SUMO
lane, every successor of lanelet2's routing graph is a SUMO connection, every centreline lies within
:data:`MAX_CENTERLINE_DEVIATION_M` of its lanes (both ways), and netconvert says nothing about the network's
structure (:data:`STRUCTURE_WARNINGS`), and every stop line placed lies within
:data:`~hctrl_sumo.maps.sumo_stops.STOP_LINE_TOLERANCE_M` of where its SUMO lane stops. A conversion that misses one of them still writes its outputs, for
inspection, and names each miss in :attr:`ConversionReport.problems`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import sumolib

from hctrl_sumo.errors import MapError
from hctrl_sumo.fileio import atomic_write_json, atomic_write_text, staging_dir
from hctrl_sumo.maps.lanelet_map import LaneletMap, load_map
from hctrl_sumo.maps.sumo_check import check_net
from hctrl_sumo.maps.sumo_plain import run_netconvert, write_plain
from hctrl_sumo.maps.sumo_stops import STOP_LINE_TOLERANCE_M, stop_line_deviation
from hctrl_sumo.maps.sumo_topology import build_topology

MAX_CENTERLINE_DEVIATION_M = 0.3
"""Largest distance allowed between a lanelet centreline and its SUMO lanes, metres."""

STRUCTURE_WARNINGS = (
    "self-looped", "is not connected", "is not known", "could not be set", "could not set connection",
    "removing", "removed", "ignoring",
)
"""netconvert warnings (lower-case fragments) that mean the network's structure is not the one written: an edge
or connection dropped, a lane nobody drives into or out of."""


@dataclass(frozen=True)
class ConversionReport:
    """What a conversion produced and how faithful it is.

    :param map: the ``.osm`` file converted.
    :param lanelets: number of lanelets in the map.
    :param lanelets_mapped: lanelets carried by at least one SUMO lane.
    :param routing_successors: successor pairs in lanelet2's routing graph.
    :param successors_connected: of those, pairs whose lanes are connected in SUMO.
    :param max_centerline_deviation_m: largest distance between a lanelet centreline and its SUMO lane shapes,
        metres, measured both ways on the written network (centreline to lanes, lanes to the centrelines they
        carry), edge lanes and internal lanes together.
    :param netconvert_ok: netconvert wrote the network.
    :param structure_warnings: netconvert's warnings about the network's structure (:data:`STRUCTURE_WARNINGS`).
    :param seconds: wall time of the conversion, netconvert included.
    :param net: the written ``.net.xml``.
    :param lanes: the written ``.lanes.json``.
    :param regulatory_elements: per subtype (and ``ref_line`` for the stop lines), how many were read and mapped,
        and each one ignored with its id and why: ``{subtype: {"read", "mapped", "ignored": [{"id", "why"}]}}``.
    :param max_stop_line_deviation_m: largest distance between a mapped stop line and where the SUMO lane
        stops (its end less its ``stopOffset``), measured on the written network, metres.
    """

    map: str
    lanelets: int
    lanelets_mapped: int
    routing_successors: int
    successors_connected: int
    max_centerline_deviation_m: float
    netconvert_ok: bool
    structure_warnings: tuple[str, ...]
    seconds: float
    net: str
    lanes: str
    regulatory_elements: dict[str, dict[str, Any]] = field(default_factory=dict, hash=False)
    max_stop_line_deviation_m: float = 0.0

    @property
    def problems(self) -> list[str]:
        """Each guarantee of the module docstring that this conversion misses, as a short phrase."""
        out = []
        if self.lanelets_mapped < self.lanelets:
            out.append(f"{self.lanelets - self.lanelets_mapped} of {self.lanelets} lanelets have no SUMO lane")
        if self.successors_connected < self.routing_successors:
            missing = self.routing_successors - self.successors_connected
            out.append(f"{missing} of {self.routing_successors} lanelet successors are not connected")
        if not self.max_centerline_deviation_m <= MAX_CENTERLINE_DEVIATION_M:
            out.append(f"a centreline is {self.max_centerline_deviation_m:.2f} m from its SUMO lanes "
                       f"(at most {MAX_CENTERLINE_DEVIATION_M} m)")
        if not self.max_stop_line_deviation_m <= STOP_LINE_TOLERANCE_M:
            out.append(f"a stop line is {self.max_stop_line_deviation_m:.2f} m from where its SUMO lane stops "
                       f"(at most {STOP_LINE_TOLERANCE_M} m)")
        if self.structure_warnings:
            out.append(f"netconvert: {self.structure_warnings[0]}"
                       + (f" (and {len(self.structure_warnings) - 1} more)" if len(self.structure_warnings) > 1 else ""))
        return out

    def to_json(self) -> dict[str, Any]:
        """The ``hctrl convert --json`` object."""
        keys = (
            "map", "lanelets", "lanelets_mapped", "routing_successors", "successors_connected",
            "max_centerline_deviation_m", "netconvert_ok", "structure_warnings", "seconds", "regulatory_elements",
            "max_stop_line_deviation_m",
        )
        out = {k: asdict(self)[k] for k in keys}
        out["structure_warnings"] = list(self.structure_warnings)
        out["problems"] = self.problems
        return out


def convert_map(osm_path: str | Path, out_dir: str | Path) -> ConversionReport:
    """Convert a Lanelet2 map into ``out_dir/<stem>.net.xml`` with its plain XML and lanelet index.

    :param osm_path: the Lanelet2 ``.osm`` map.
    :param out_dir: folder for the outputs (created; left untouched when the conversion fails).
    :returns: the conversion report.
    :raises MapError: the map cannot be read, or netconvert fails on it.
    """
    started = time.perf_counter()
    lmap = load_map(osm_path)
    stem = Path(osm_path).stem.lstrip(".") or "map"
    topo = build_topology(lmap)
    out = Path(out_dir)
    with staging_dir(out) as stage:
        nod, edg, con = write_plain(topo, stage, stem)
        net_path = stage / f"{stem}.net.xml"
        ok, messages = run_netconvert(nod, edg, con, net_path)
        if not ok:
            lines = messages.splitlines() or ["no output"]
            first_error = next((x for x in lines if x.startswith("Error")), lines[-1])
            raise MapError(f"{osm_path}: netconvert failed: {first_error}")
        check = check_net(topo, net_path)
        stop_deviation = stop_line_deviation(net_path, topo.stops.stop_lines)
        atomic_write_text(stage / f"{stem}.netconvert.log", messages + "\n")
        atomic_write_json(stage / f"{stem}.lanes.json", {str(k): v for k, v in sorted(check.lanes.items())})
    pairs = successor_pairs(lmap)
    return ConversionReport(
        map=str(osm_path),
        lanelets=len(topo.lanelets),
        lanelets_mapped=sum(1 for v in check.lanes.values() if v),
        routing_successors=len(pairs),
        successors_connected=len(pairs & check.transitions),
        max_centerline_deviation_m=round(check.max_deviation_m, 4),
        netconvert_ok=ok,
        structure_warnings=structure_warnings(messages),
        seconds=round(time.perf_counter() - started, 3),
        net=str(out / f"{stem}.net.xml"),
        lanes=str(out / f"{stem}.lanes.json"),
        regulatory_elements=topo.stops.tally.to_json(),
        max_stop_line_deviation_m=round(stop_deviation, 4),
    )


def convert_folder(folder: str | Path, out_dir: str | Path) -> Iterator[tuple[Path, ConversionReport | MapError]]:
    """Convert every ``.osm`` map of ``folder`` (hidden ones too) into ``out_dir``, one after the other.

    A map that cannot be converted is yielded with its error, and the others are still converted.

    :param folder: folder of Lanelet2 maps.
    :param out_dir: folder for the outputs of all of them (``<stem>.*`` per map).
    :returns: (map, its report or its error), in the order of the maps' names.
    :raises MapError: ``folder`` is no folder or holds no ``.osm`` file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MapError(f"{folder}: map folder not found")
    maps = sorted(p for p in folder.glob("*.osm") if p.is_file())
    if not maps:
        raise MapError(f"{folder}: no .osm map in this folder")
    return _convert_each(maps, Path(out_dir))


def _convert_each(maps: list[Path], out_dir: Path) -> Iterator[tuple[Path, ConversionReport | MapError]]:
    stems: dict[str, Path] = {}
    for osm in maps:
        stem = osm.stem.lstrip(".") or "map"
        if stem in stems:
            yield osm, MapError(f"{osm}: its outputs would overwrite those of {stems[stem].name} ({stem}.*)")
            continue
        stems[stem] = osm
        try:
            yield osm, convert_map(osm, out_dir)
        except MapError as exc:
            yield osm, exc


def structure_warnings(messages: str) -> tuple[str, ...]:
    """netconvert's warnings in ``messages`` that concern the network's structure (:data:`STRUCTURE_WARNINGS`)."""
    return tuple(
        line.strip() for line in messages.splitlines()
        if line.startswith("Warning") and any(w in line.lower() for w in STRUCTURE_WARNINGS)
    )


def successor_pairs(lmap: LaneletMap) -> set[tuple[int, int]]:
    """(lanelet, successor) pairs of the lanelet2 routing graph (no lane changes)."""
    return {
        (ll.id, s.id) for ll in lmap.lanelet_map.laneletLayer for s in lmap.routing_graph.following(ll, False)
    }


def unroutable_pairs(lmap: LaneletMap, net_path: str | Path, lanes: dict[str, list[str]]) -> list[tuple[int, int]]:
    """Entry/exit lanelet pairs that lanelet2 can route but a SUMO passenger car cannot.

    Entries are lanelets with no predecessor, exits lanelets with no successor.

    :param lmap: the loaded map.
    :param net_path: the converted network.
    :param lanes: the ``.lanes.json`` mapping.
    :returns: the failing (entry, exit) pairs; empty when all routes exist in SUMO.
    """
    net = sumolib.net.readNet(str(net_path))
    graph = lmap.routing_graph
    layer = lmap.lanelet_map.laneletLayer
    entries = [ll for ll in layer if not graph.previous(ll, False)]
    exits = [ll for ll in layer if not graph.following(ll, False)]

    def normal_edge(lid: int, first: bool):
        ids = [x for x in lanes[str(lid)] if not x.startswith(":")]
        return net.getLane(ids[0] if first else ids[-1]).getEdge() if ids else None

    failing = []
    for entry in entries:
        for exit_ in exits:
            if graph.getRoute(entry, exit_) is None and entry.id != exit_.id:
                continue
            src, dst = normal_edge(entry.id, True), normal_edge(exit_.id, False)
            if src is None or dst is None:
                failing.append((entry.id, exit_.id))
                continue
            path, _cost = net.getShortestPath(src, dst, vClass="passenger")
            if path is None:
                failing.append((entry.id, exit_.id))
    return failing


__all__ = [
    "MAX_CENTERLINE_DEVIATION_M", "ConversionReport", "convert_folder", "convert_map", "structure_warnings", "successor_pairs",
    "unroutable_pairs",
]
