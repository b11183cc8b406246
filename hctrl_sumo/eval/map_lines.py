"""A Lanelet2 map drawn as the figures show it: lanelet areas in light grey, kerbs black, markings grey, virtual
lines dotted; and vehicles' oriented boxes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Polygon

from hctrl_sumo.maps.lanelet_map import load_map


@dataclass(frozen=True)
class MapLines:
    """A map's lanelet shapes, ready to draw: lanelet areas and boundary lines by style.

    :param areas: lanelet polygons (left bound then reversed right bound), (P, 2) each.
    :param lines: ``(xy, style)`` per boundary line string, style one of ``curb``, ``solid``, ``dashed``,
        ``virtual``, ``stop``.
    """

    areas: list[np.ndarray]
    lines: list[tuple[np.ndarray, str]]

    def bounds(self) -> tuple[float, float, float, float]:
        """x min, x max, y min, y max of every line (m)."""
        xy = np.concatenate([a for a, _ in self.lines] + self.areas)
        return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def _line_style(attributes: Any) -> str:
    kind = attributes["type"] if "type" in attributes else ""
    subtype = attributes["subtype"] if "subtype" in attributes else ""
    if kind in ("curbstone", "road_border", "guard_rail", "fence", "wall"):
        return "curb"
    if kind == "virtual":
        return "virtual"
    if kind == "stop_line":
        return "stop"
    if kind in ("line_thin", "line_thick"):
        return "dashed" if "dashed" in subtype else "solid"
    return "other"


def map_lines(map_path: str | Path) -> MapLines:
    """The lanelet areas and boundary line strings of a Lanelet2 map, in the dataset's projected metres.

    :raises MapError: an unreadable map.
    """
    lmap = load_map(map_path).lanelet_map
    areas = []
    for ll in lmap.laneletLayer:
        left = np.array([(p.x, p.y) for p in ll.leftBound])
        right = np.array([(p.x, p.y) for p in ll.rightBound])
        areas.append(np.vstack([left, right[::-1]]))
    lines = []
    for ls in lmap.lineStringLayer:
        style = _line_style(ls.attributes)
        if style == "other" or len(ls) < 2:
            continue
        lines.append((np.array([(p.x, p.y) for p in ls]), style))
    return MapLines(areas, lines)


_LINE_KW = {
    "curb": {"color": "0.15", "lw": 1.4, "ls": "-"},
    "solid": {"color": "0.45", "lw": 0.9, "ls": "-"},
    "dashed": {"color": "0.45", "lw": 0.9, "ls": (0, (5, 4))},
    "virtual": {"color": "0.72", "lw": 0.6, "ls": (0, (2, 3))},
    "stop": {"color": "0.3", "lw": 1.4, "ls": "-"},
}


def draw_map(ax: Axes, lines: MapLines) -> None:
    """Lanelet areas (light grey) and boundaries (kerbs black, markings grey, virtual lines dotted)."""
    for area in lines.areas:
        ax.add_patch(Polygon(area, closed=True, facecolor="0.93", edgecolor="none", zorder=0))
    for xy, style in lines.lines:
        ax.plot(xy[:, 0], xy[:, 1], zorder=1, gid="map", **_LINE_KW[style])
    ax.set_aspect("equal")
    ax.set_facecolor("white")


def box_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of an oriented box centred at ``x, y`` (m), heading in radians."""
    c, s = math.cos(heading), math.sin(heading)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [0.5 * length, 0.5 * width]
    return np.column_stack([x + half[:, 0] * c - half[:, 1] * s, y + half[:, 0] * s + half[:, 1] * c])
