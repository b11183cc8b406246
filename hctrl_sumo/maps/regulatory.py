"""The regulatory elements of a Lanelet2 map, read for the SUMO conversion, and the tally of what became of them.

Which SUMO counterpart each element gets (applied by :mod:`hctrl_sumo.maps.sumo_stops` and
:mod:`hctrl_sumo.maps.sumo_right_of_way`):

- ``right_of_way``: its yield lanelets wait for its right-of-way lanelets (prohibitions, edge priorities). When
  one of the signs it ``refers`` to reads as STOP (:func:`reads_as_stop`), its yield lanelets' links are stop links.
- ``all_way_stop``: the junction its lanelets enter is an ``allway_stop`` node.
- ``speed_limit``: the speed of the lanes of the lanelets that refer to it (lanelet2's traffic rules read it).
- ``traffic_light`` and every other subtype: ignored, each named with the reason.

The ``ref_line`` (stop line) of an element is where its yield lanelets stop: see :mod:`hctrl_sumo.maps.sumo_stops`.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hctrl_sumo.maps.lanelet_map import LaneletMap

#: Sign codes that read as STOP once a country prefix is taken off: the US MUTCD's R1-1, the German StVO's 206,
#: and the word itself.
STOP_SIGN_CODES = frozenset({"r1-1", "206", "stop", "stop_sign", "stopsign"})

_COUNTRY_PREFIX = re.compile(r"^[a-z]{2}(?:(?=[a-z]?\d)|[_-](?=stop))")


def reads_as_stop(subtype: str) -> bool:
    """Whether a traffic sign's subtype means STOP: ``usR1-1``, ``de206``, ``206``, ``stop``, ``cn_stop``.

    Lanelet2 names a sign by its country's code with the country in front (``de206``, ``usR1-1``).
    """
    s = subtype.strip().lower()
    return s in STOP_SIGN_CODES or _COUNTRY_PREFIX.sub("", s) in STOP_SIGN_CODES


@dataclass(frozen=True)
class Element:
    """One regulatory element as the converter needs it.

    :param kind: ``yield`` (a ``right_of_way`` without a stop sign), ``stop`` (with one), ``all_way_stop``,
        ``speed_limit`` or ``other``.
    :param lanelets: its yield lanelets (``all_way_stop``: all its lanelets), in the element's order.
    :param stop_lines: its ``ref_line`` members: (line id, points (n, 2)).
    :param users: lanelets that refer to it.
    """

    id: int
    subtype: str
    kind: str
    lanelets: tuple[int, ...]
    stop_lines: tuple[tuple[int, np.ndarray], ...]
    users: tuple[int, ...]


def _lines(reg, role: str) -> list:
    params = reg.parameters
    return list(params[role]) if role in params.keys() else []


def read_elements(lmap: LaneletMap) -> list[Element]:
    """Every regulatory element of the map, in the order of their ids."""
    users: dict[int, list[int]] = defaultdict(list)
    for ll in lmap.lanelet_map.laneletLayer:
        for reg in ll.regulatoryElements:
            users[reg.id].append(ll.id)
    out = []
    for reg in sorted(lmap.lanelet_map.regulatoryElementLayer, key=lambda r: r.id):
        subtype = reg.attributes["subtype"] if "subtype" in reg.attributes else ""
        lanelets: list[int] = []
        if subtype == "all_way_stop":
            kind = "all_way_stop"
            lanelets = [x.id for x in _lines(reg, "yield")]
        elif subtype == "right_of_way" and hasattr(reg, "yieldLanelets"):
            signs = [ls.attributes["subtype"] for ls in _lines(reg, "refers") if "subtype" in ls.attributes]
            kind = "stop" if any(reads_as_stop(s) for s in signs) else "yield"
            lanelets = [x.id for x in reg.yieldLanelets()]
        elif subtype == "speed_limit":
            kind = "speed_limit"
        else:
            kind = "other"
        stop_lines = tuple(
            (ls.id, np.array([[p.x, p.y] for p in ls], dtype=float)) for ls in _lines(reg, "ref_line") if len(ls) >= 2
        )
        out.append(Element(reg.id, subtype or "(none)", kind, tuple(lanelets), stop_lines, tuple(sorted(users[reg.id]))))
    return out


@dataclass
class Tally:
    """What became of each element and stop line: ``mapped`` or ``ignored`` with the reason, by subtype."""

    read: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    mapped: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    ignored: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))

    def mark(self, subtype: str, ident: int, why: str | None) -> None:
        """Count ``ident`` of ``subtype`` as read, and as mapped (``why`` None) or ignored for ``why``."""
        self.read[subtype] += 1
        if why is None:
            self.mapped[subtype] += 1
        else:
            self.ignored[subtype].append({"id": ident, "why": why})

    def to_json(self) -> dict[str, dict[str, Any]]:
        """``{subtype: {"read": n, "mapped": n, "ignored": [{"id", "why"}, ...]}}``, subtypes sorted."""
        return {
            k: {"read": self.read[k], "mapped": self.mapped.get(k, 0), "ignored": list(self.ignored.get(k, []))}
            for k in sorted(self.read)
        }
