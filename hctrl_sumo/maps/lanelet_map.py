"""Load an INTERACTION-style Lanelet2 map with the lanelet2 library.

The map is projected as the INTERACTION dev-kit does it, with ``UtmProjector(Origin(0, 0))``, so the projected
x/y are the recordings' frame. Traffic rules are lanelet2's German rules for vehicles, and the routing graph is
built from them.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import lanelet2
import lanelet2.core
import lanelet2.geometry
import lanelet2.io
import lanelet2.projection
import lanelet2.routing
import lanelet2.traffic_rules

from hctrl_sumo.errors import MapError
from hctrl_sumo.fileio import check_input

MAX_LANELET_LENGTH_M = 10_000.0
"""Longest lanelet boundary accepted (m); longer ones come from misplaced nodes and would make conversion crawl."""

DEFAULT_SPEED_LIMIT_KMH = 50.0
"""Speed limit (km/h) of a lanelet that the map gives none: the German rules' limit in town (``location=urban``)."""


@dataclass(frozen=True)
class LaneletMap:
    """A loaded Lanelet2 map with everything needed to route on it.

    :param path: the ``.osm`` file it was read from.
    :param lanelet_map: the lanelet2 map, in projected metres.
    :param projector: ``UtmProjector(Origin(0, 0))``, the dataset's projection.
    :param traffic_rules: lanelet2's German rules for vehicles.
    :param routing_graph: lanelet2 routing graph built with ``traffic_rules``.
    """

    path: Path
    lanelet_map: lanelet2.core.LaneletMap
    projector: lanelet2.projection.UtmProjector
    traffic_rules: lanelet2.traffic_rules.TrafficRules
    routing_graph: lanelet2.routing.RoutingGraph

    def speed_limit(self, lanelet: lanelet2.core.Lanelet) -> float:
        """The speed limit (m/s) of ``lanelet``: its speed-limit element's, else the German rules' for its
        ``location`` tag; :data:`DEFAULT_SPEED_LIMIT_KMH` where neither gives one (the rules answer 0 for a
        location they do not know, such as ``city``, and a lane of speed 0 would hold SUMO's drivers still)."""
        kmh = float(self.traffic_rules.speedLimit(lanelet).speedLimit)
        return (kmh if 0.0 < kmh < math.inf else DEFAULT_SPEED_LIMIT_KMH) / 3.6


def _first_error(errors: list[str]) -> str:
    """The most telling line of lanelet2's parser error list (it starts with a generic header line)."""
    lines = [e.strip().lstrip("- ").strip() for e in errors if e.strip()]
    specific = [line for line in lines if not line.lower().startswith("errors ocurred")]
    return (specific or lines or ["unknown parser error"])[0]


def _bad_coordinate(path: Path) -> str | None:
    """The first node whose lat or lon is not a number (lanelet2 reads it as 0 without a word) or is out of range
    (lanelet2 wraps a longitude beyond 180 degrees)."""
    try:
        for _, el in ET.iterparse(path):
            if el.tag == "node":
                for key, limit in (("lat", 90.0), ("lon", 180.0)):
                    value = el.get(key)
                    try:
                        number = float(value)  # type: ignore[arg-type]
                    except (TypeError, ValueError):
                        return f"node {el.get('id')}: {key} {value!r} is not a number"
                    if not abs(number) <= limit:
                        return f"node {el.get('id')}: {key} {value} is outside [-{limit:g}, {limit:g}]"
            el.clear()
    except ET.ParseError:  # lanelet2's parser read it; whatever it objects to was reported by lanelet2
        return None
    return None


def load_map(path: str | Path) -> LaneletMap:
    """Read a Lanelet2 ``.osm`` map and build its projector, traffic rules and routing graph.

    :param path: the map file.
    :returns: the loaded map.
    :raises MapError: the file is missing, is not OSM XML, a node's lat/lon is not a number, it holds no
        lanelets, or a lanelet lacks a boundary or is longer than :data:`MAX_LANELET_LENGTH_M` (one line naming
        the file and the problem).
    """
    path = check_input(path, MapError, "map file")
    projector = lanelet2.projection.UtmProjector(lanelet2.io.Origin(0, 0))
    try:
        lanelet_map, errors = lanelet2.io.loadRobust(str(path), projector)
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())
        raise MapError(f"{path}: not a readable Lanelet2 OSM file ({detail})") from None
    if errors:
        raise MapError(f"{path}: invalid Lanelet2 map: {_first_error(list(errors))}")
    bad = _bad_coordinate(path)
    if bad:
        raise MapError(f"{path}: invalid Lanelet2 map: {bad}")
    if len(lanelet_map.laneletLayer) == 0:
        raise MapError(f"{path}: the map contains no lanelets")
    for ll in lanelet_map.laneletLayer:
        for side, bound in (("left", ll.leftBound), ("right", ll.rightBound)):
            if len(bound) < 2:
                raise MapError(f"{path}: lanelet {ll.id} has no usable {side} boundary (fewer than 2 points)")
            length = lanelet2.geometry.length(bound)
            if not length <= MAX_LANELET_LENGTH_M:
                raise MapError(f"{path}: lanelet {ll.id}: {side} boundary is {length / 1000:.0f} km long (at most "
                               f"{MAX_LANELET_LENGTH_M / 1000:.0f} km; are its nodes' coordinates right?)")
    traffic_rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    routing_graph = lanelet2.routing.RoutingGraph(lanelet_map, traffic_rules)
    return LaneletMap(
        path=path,
        lanelet_map=lanelet_map,
        projector=projector,
        traffic_rules=traffic_rules,
        routing_graph=routing_graph,
    )
