"""Generated Lanelet2 maps: roundabouts, intersections, merges and diverges, written with lanelet2's own writer.

Each ``build_*`` function makes a map from explicit parameters (so a map can be rebuilt from its parameters,
for a recording made on it, say); each strategy of the same name draws those parameters with hypothesis and
returns them as a :class:`MapSpec`, whose :meth:`MapSpec.write` writes the ``.osm``. The maps are tagged as the
INTERACTION maps and the bundled ones (``maps/build_maps.py``, whose builder they use): ``lanelet`` relations
``subtype=road, one_way=yes, location=urban`` with one ``speed_limit``, boundaries ``line_thin``, ``curbstone`` or
``virtual``, ``right_of_way`` elements where a lanelet yields (with a STOP sign, ``usR1-1``, where it stops), an
``all_way_stop`` whose lanelets end at their ``ref_line`` stop lines; right-hand traffic, projected with
``UtmProjector(Origin(0, 0))`` so that the x/y of the map lie around (100, 100) m.

- :func:`roundabouts`: 3-5 arms, 1-3 ring lanes, entries merging into and exits leaving the outer ring lane,
  with ring pieces between an entry and the next exit as short as 1 m, and right-turn bypasses;
- :func:`intersections`: 3-5 arms, a turning lanelet from every arm to every other, curved so that some
  turning lanelets cross each other more than once; no rule, a major road, STOP signs on the minor arms, or an
  all-way stop, with stop lines at the arms' ends or some metres before them;
- :func:`ramps`: a road of 1-2 lanes with on- and off-ramps on its right, merges and diverges a few metres apart.
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lanelet2.io
import numpy as np
from lanelet2.core import AllWayStop, AttributeMap, LaneletWithStopLine
from hypothesis import assume
from hypothesis import strategies as st
from lanelet2.projection import UtmProjector

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "maps"))
from build_maps import _MapBuilder  # noqa: E402

#: Tag on a ``right_of_way`` element naming the sign it refers to; :meth:`MapSpec.write` turns it into the
#: ``refers`` member, which lanelet2's Python constructor of the element does not take.
REFERS_TAG = "hctrl:refers"
CENTRE = np.array([100.0, 100.0])
"""Centre of every generated map, metres."""
STEP_M = 1.5
"""Largest distance between the points of a generated boundary, metres."""


@dataclass(frozen=True)
class MapSpec:
    """A generated map: which builder and with what parameters.

    :param kind: ``roundabout``, ``intersection`` or ``ramps``.
    :param params: the builder's keyword arguments.
    """

    kind: str
    params: dict[str, Any] = field(hash=False)

    def build(self):
        """The lanelet2 map."""
        return BUILDERS[self.kind](**self.params)

    def write(self, path: str | Path) -> Path:
        """Write the map as a Lanelet2 ``.osm`` with lanelet2's writer.

        :param path: the file to write.
        :returns: ``path``.
        """
        lanelet2.io.write(str(path), self.build(), UtmProjector(lanelet2.io.Origin(0.0, 0.0)))
        tree = ET.parse(path)
        for rel in tree.getroot().iter("relation"):
            for tag in [t for t in rel.findall("tag") if t.get("k") == REFERS_TAG]:
                rel.remove(tag)
                rel.insert(0, ET.Element("member", {"type": "way", "ref": tag.get("v"), "role": "refers"}))
        tree.write(path, encoding="UTF-8", xml_declaration=True)
        return Path(path)


# --- geometry --------------------------------------------------------------------------------------------------


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def _left(v: np.ndarray) -> np.ndarray:
    return np.array([-v[1], v[0]])


def _bezier(p0: np.ndarray, d0: np.ndarray, p3: np.ndarray, d3: np.ndarray, k0: float, k3: float) -> np.ndarray:
    """Cubic Bezier from ``p0`` heading ``d0`` to ``p3`` heading ``d3`` (unit vectors), control arms ``k0``, ``k3`` m."""
    p1, p2 = p0 + k0 * d0, p3 - k3 * d3
    rough = np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1) + np.linalg.norm(p3 - p2)
    t = np.linspace(0.0, 1.0, max(3, int(math.ceil(rough / STEP_M)) + 1))[:, None]
    pts = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    pts[0], pts[-1] = p0, p3
    return pts


def _offset(centre: np.ndarray, by: float, d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """``centre`` moved ``by`` metres to its left (negative: right), along its normals; at the two ends along
    the normals of the exact headings ``d0`` and ``d1``, so that the ends meet the neighbouring lanelets' points."""
    d = np.gradient(centre, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    d[0], d[-1] = d0, d1
    return centre + by * np.column_stack((-d[:, 1], d[:, 0]))


def _circle(radius: float, a0: float, a1: float) -> np.ndarray:
    n = max(2, int(math.ceil(abs(a1 - a0) * radius / STEP_M)))
    a = np.linspace(a0, a1, n + 1)
    return CENTRE + radius * np.column_stack((np.cos(a), np.sin(a)))


def _crossings(a: np.ndarray, b: np.ndarray) -> int:
    """How often two polylines cross (proper crossings of their segments)."""
    p, r = a[:-1], np.diff(a, axis=0)
    q, s = b[:-1], np.diff(b, axis=0)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]
    qp = q[None] - p[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]) / denom
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / denom
    return int(np.sum((np.abs(denom) > 1e-12) & (t > 1e-9) & (t < 1 - 1e-9) & (u > 1e-9) & (u < 1 - 1e-9)))


def well_formed(lanelet_map) -> bool:
    """Whether every lanelet of ``lanelet_map`` is a clean strip: neither boundary crosses itself or the other,
    and the centreline never turns by more than 60 degrees from one point to the next (no loop or kink)."""
    for ll in lanelet_map.laneletLayer:
        left, right = (np.array([(p.x, p.y) for p in bound]) for bound in (ll.leftBound, ll.rightBound))
        if _crossings(left, right) or _crossings(left, left) or _crossings(right, right):
            return False
        d = np.diff(np.array([(p.x, p.y) for p in ll.centerline]), axis=0)
        turn = np.abs(np.arctan2(d[1:, 1], d[1:, 0]) - np.arctan2(d[:-1, 1], d[:-1, 0]))
        if np.any(np.minimum(turn, 2.0 * np.pi - turn) > np.radians(60.0)):
            return False
    return True


def _lane(b: _MapBuilder, centre: np.ndarray, width: float, d0: np.ndarray, d1: np.ndarray):
    """A lanelet around ``centre`` (headings ``d0``, ``d1`` at its ends) with virtual boundaries of its own."""
    left = b.line(_offset(centre, 0.5 * width, d0, d1), "virtual")
    right = b.line(_offset(centre, -0.5 * width, d0, d1), "virtual")
    return b.lanelet(left, right, centre)


def _leg(b: _MapBuilder, angle: float, near: float, length: float, width: float):
    """An arm's two lanelets, in (towards the centre) and out, sharing their centre line; returns (in, out)."""
    u, n = _unit(angle), _left(_unit(angle))
    p_near, p_far = CENTRE + near * u, CENTRE + (near + length) * u
    axis = _straight(p_near, p_far)
    centre_line = b.line(axis, "line_thin", "solid")
    incoming = b.lanelet(centre_line.invert(), b.line((axis + width * n)[::-1], "curbstone", "low"),
                         (axis + 0.5 * width * n)[::-1])
    outgoing = b.lanelet(centre_line, b.line(axis - width * n, "curbstone", "low"), axis - 0.5 * width * n)
    return incoming, outgoing


def _straight(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    n = max(1, int(math.ceil(np.linalg.norm(q - p) / STEP_M)))
    return p + np.linspace(0.0, 1.0, n + 1)[:, None] * (q - p)


# --- roundabouts -----------------------------------------------------------------------------------------------

#: Smallest radius of a roundabout's outer ring lane, metres.
MIN_OUTER_RADIUS_M = 12.0
#: Space between a right-turn bypass and the ring, metres (a bypass goes round the ring, never across it).
BYPASS_CLEARANCE_M = 1.0
#: Widest turn a right-turn bypass makes, from its arm to the next, degrees: a bypass to an arm farther round
#: keeps clear of the ring only by pushing every leg out, the more steeply the wider the turn (over 150 draws:
#: lanelets of at most 228 m with this limit, 367 m with 160 degrees; the legs of one map ended up 1.2 km from
#: the ring for a turn of 177 degrees). A bypass asked for across a wider gap is left out.
MAX_BYPASS_TURN_DEG = 150.0


def build_roundabout(front: list[float], between: list[float], ring_lanes: int, width: float,
                     yield_entries: bool, bypass: list[bool], approach: float):
    """A counter-clockwise roundabout whose size follows from its ring pieces.

    Going round the outer ring lane, arm k's exit leaves it, ``front[k]`` metres on arm k's entry joins it,
    and ``between[k]`` metres on arm k+1's exit leaves it. Pieces of 5 m or more are stretched alike where the
    ring would otherwise be smaller than :data:`MIN_OUTER_RADIUS_M`; the shorter ones keep their length.

    :param front: ring length from each arm's exit to its entry, metres.
    :param between: ring length from each arm's entry to the next arm's exit, metres.
    :param ring_lanes: 1-3 side-by-side ring lanes; entries and exits meet the outer one.
    :param width: lane width, metres.
    :param yield_entries: each entry yields to the ring lanelet it merges with (``right_of_way``).
    :param bypass: per arm, whether a right-turn lane leaves its entry before the ring and joins the next arm's
        exit (with a short ring piece from the entry to that exit, a loop through one junction area, as on FT),
        keeping :data:`BYPASS_CLEARANCE_M` outside the ring; only where the next arm is at most
        :data:`MAX_BYPASS_TURN_DEG` farther round.
    :param approach: distance from the outer ring lane to the legs' inner ends, metres (longer where the legs of
        neighbouring arms would overlap, or where a bypass would come closer to the ring).
    """
    b = _MapBuilder(speed_limit="30kmh")
    pieces = [x for pair in zip(front, between, strict=True) for x in pair]
    short = sum(x for x in pieces if x < 5.0)
    long_ = sum(x for x in pieces if x >= 5.0)
    stretch = max(1.0, (2.0 * math.pi * MIN_OUTER_RADIUS_M - short) / max(long_, 1e-9))
    pieces = [x if x < 5.0 else x * stretch for x in pieces]
    outer = sum(pieces) / (2.0 * math.pi)
    radius = outer - (ring_lanes - 1) * width
    cuts = np.concatenate(([0.0], np.cumsum(pieces) / outer))  # event m at cuts[m]: even exits, odd entries
    bounds = [radius - 0.5 * width + i * width for i in range(ring_lanes + 1)]
    ring = []
    for m in range(len(pieces)):
        a0, a1 = cuts[m], cuts[m + 1]
        lines = [b.line(_circle(r, a0, a1), "line_thin", "solid") for r in bounds]
        lines[0] = b.line(_circle(bounds[0], a0, a1), "curbstone", "low")
        lines[-1] = b.line(_circle(bounds[-1], a0, a1), *(("virtual", None) if m % 2 == 0 else ("curbstone", "low")))
        ring.append([b.lanelet(lines[i], lines[i + 1], _circle(radius + i * width, a0, a1)) for i in range(ring_lanes)])
    axes = [0.5 * (cuts[2 * k] + cuts[2 * k + 1]) for k in range(len(front))]
    gaps = [(axes[(k + 1) % len(axes)] - axes[k]) % (2.0 * math.pi) for k in range(len(axes))]
    near = max(outer + approach, (2.0 * width + 3.0) / min(gaps))
    bypasses = [(axes[k], axes[(k + 1) % len(axes)]) for k in range(len(axes))
                if bypass[k] and gaps[k] <= math.radians(MAX_BYPASS_TURN_DEG) + 1e-9]
    while any(_reach(_bypass(near, a, a_next, width)) < outer + width + BYPASS_CLEARANCE_M for a, a_next in bypasses):
        near += 0.5
    for k, axis in enumerate(axes):
        u, n = _unit(axis), _left(_unit(axis))
        _leg(b, axis, near, 25.0, width)
        a_out, a_in = cuts[2 * k], cuts[2 * k + 1]
        p_out, t_out = CENTRE + outer * _unit(a_out), _left(_unit(a_out))
        end = CENTRE + near * u - 0.5 * width * n
        arm = 0.4 * float(np.linalg.norm(end - p_out))
        _lane(b, _bezier(p_out, t_out, end, u, arm, arm), width, t_out, u)
        p_in, t_in = CENTRE + outer * _unit(a_in), _left(_unit(a_in))
        start = CENTRE + near * u + 0.5 * width * n
        arm = 0.4 * float(np.linalg.norm(p_in - start))
        entry = _lane(b, _bezier(start, -u, p_in, t_in, arm, arm), width, -u, t_in)
        if yield_entries:
            b.right_of_way([ring[2 * k][-1]], [entry], None)
    for axis, next_axis in bypasses:
        _lane(b, _bypass(near, axis, next_axis, width), width, -_unit(axis), _unit(next_axis))
    return b.map


def _bypass(near: float, axis: float, next_axis: float, width: float) -> np.ndarray:
    """Centreline of a right-turn bypass from the inner end of the incoming leg at ``axis`` to that of the
    outgoing leg at ``next_axis`` (both ``near`` metres from the centre)."""
    u, u_next = _unit(axis), _unit(next_axis)
    start = CENTRE + near * u + 0.5 * width * _left(u)
    end = CENTRE + near * u_next - 0.5 * width * _left(u_next)
    arm = 0.35 * float(np.linalg.norm(end - start))
    return _bezier(start, -u, end, u_next, arm, arm)


def _reach(centre: np.ndarray) -> float:
    """Smallest distance of ``centre`` from the roundabout's centre, metres."""
    return float(np.min(np.linalg.norm(centre - CENTRE, axis=1)))


#: Two ring lanes and a bypass on each of four arms: where bypasses cut across the ring, one junction area
#: held the whole ring and the inner ring lanelets, entered only by lane changes, had no SUMO lane.
TWO_LANE_RING_WITH_BYPASSES = MapSpec("roundabout", {
    "front": [10.0] * 4, "between": [10.0] * 4, "ring_lanes": 2, "width": 3.5, "yield_entries": True,
    "bypass": [True] * 4, "approach": 6.0,
})


@st.composite
def roundabouts(draw: st.DrawFn) -> MapSpec:
    """Roundabouts of 3-5 arms and 1-3 ring lanes, some ring pieces 1-4 m long (module docstring)."""
    n = draw(st.integers(3, 5))
    front = draw(st.lists(st.floats(8.0, 14.0), min_size=n, max_size=n))
    between = draw(st.lists(st.one_of(st.floats(1.0, 4.0), st.floats(8.0, 30.0)), min_size=n, max_size=n))
    spec = MapSpec("roundabout", {
        "front": front, "between": between, "ring_lanes": draw(st.integers(1, 3)),
        "width": draw(st.floats(3.0, 4.0)), "yield_entries": draw(st.booleans()),
        "bypass": draw(st.lists(st.booleans(), min_size=n, max_size=n)),
        "approach": draw(st.floats(4.0, 12.0)),
    })
    assume(well_formed(spec.build()))
    return spec


# --- intersections ---------------------------------------------------------------------------------------------


def turning_centrelines(angles: list[float], near: float, width: float,
                        arms: dict[tuple[int, int], tuple[float, float]]) -> dict[tuple[int, int], np.ndarray]:
    """Centrelines of the turning lanelets of :func:`build_intersection` (same parameters), by (from, to) arm."""
    out = {}
    for (i, j), (k0, k1) in arms.items():
        ui, uj = _unit(angles[i]), _unit(angles[j])
        start = CENTRE + near * ui + 0.5 * width * _left(ui)
        end = CENTRE + near * uj - 0.5 * width * _left(uj)
        chord = float(np.linalg.norm(end - start))
        out[(i, j)] = _bezier(start, -ui, end, uj, k0 * chord, k1 * chord)
    return out


#: Length of each arm's leg, metres.
LEG_M = 30.0


def build_intersection(angles: list[float], near: float, width: float,
                       arms: dict[tuple[int, int], tuple[float, float]], major: tuple[int, int] | None,
                       control: str = "yield", stop_back: float = 0.0):
    """An intersection: a leg per arm, a turning lanelet from each arm to each other.

    :param angles: direction of each arm from the centre, radians.
    :param near: distance of the legs' inner ends from the centre, metres.
    :param width: lane width, metres.
    :param arms: (from arm, to arm) -> the turning curve's two control arms, as fractions of its chord.
    :param major: two arms whose turning lanelets have right of way over the others' (``right_of_way``), or none.
    :param control: ``yield`` (the ``major`` rule as it is), ``stop`` (its yielding arms also stop: a ``usR1-1``
        sign, and a ``ref_line`` across the arm's incoming lanelet) or ``all_way_stop`` (one element over every
        arm's incoming lanelet, each with its ``ref_line``; ``major`` is not used).
    :param stop_back: distance of the stop lines before the incoming lanelets' ends, metres.
    """
    b = _MapBuilder(speed_limit="50kmh")
    incoming = [_leg(b, a, near, LEG_M, width)[0] for a in angles]
    turns = {}
    for (i, j), centre in turning_centrelines(angles, near, width, arms).items():
        turns[(i, j)] = _lane(b, centre, width, -_unit(angles[i]), _unit(angles[j]))

    def stop_line(arm: int):
        u = _unit(angles[arm])
        at = CENTRE + (near + stop_back) * u
        return b.line(np.array([at, at + width * _left(u)]), "stop_line")

    def sign(arm: int):
        u = _unit(angles[arm])
        at = CENTRE + (near + stop_back) * u + (width + 1.0) * _left(u)
        line = b.line(np.array([at, at + 0.6 * u]), "traffic_sign", "usR1-1")
        b.map.add(line)
        return line

    if control == "all_way_stop":
        attrs = AttributeMap({"type": "regulatory_element", "subtype": "all_way_stop"})
        stops = [LaneletWithStopLine(ll, stop_line(k)) for k, ll in enumerate(incoming)]
        element = AllWayStop(b._next("regulatory"), attrs, stops, [sign(k) for k in range(len(angles))])
        for ll in incoming:
            ll.addRegulatoryElement(element)
        b.map.add(element)
    elif major is not None:
        for i in range(len(angles)):
            if i in major:
                continue
            yielding = [ll for (f, _), ll in turns.items() if f == i]
            priority = [ll for (f, _), ll in turns.items() if f in major and any(b.conflicting(ll, y) for y in yielding)]
            if priority:
                b.right_of_way(priority, yielding, stop_line(i) if control == "stop" else None)
                if control == "stop":
                    element = max(b.map.regulatoryElementLayer, key=lambda r: r.id)
                    element.attributes[REFERS_TAG] = str(sign(i).id)
    return b.map


@st.composite
def intersections(draw: st.DrawFn) -> MapSpec:
    """Intersections of 3-5 arms in which two turning lanelets cross each other at least twice; yield, STOP signs
    or an all-way stop, stop lines at the arms' ends or 1-8 m before."""
    n = draw(st.integers(3, 5))
    base = 2.0 * math.pi / n
    angles = [k * base + draw(st.floats(-0.2, 0.2) if n < 5 else st.floats(-0.1, 0.1))
              for k in range(n)]
    width = draw(st.floats(3.0, 4.0))
    near = draw(st.floats(9.0, 16.0))
    arm = st.floats(0.15, 1.1)
    arms = {(i, j): (draw(arm), draw(arm)) for i in range(n) for j in range(n) if i != j}
    lines = turning_centrelines(angles, near, width, arms)
    keys = sorted(lines)
    assume(max(_crossings(lines[a], lines[c]) for a in keys for c in keys if a < c) >= 2)
    major = draw(st.one_of(st.none(), st.just((0, n // 2))))
    control = draw(st.sampled_from(["yield", "stop", "all_way_stop"]))
    stop_back = draw(st.one_of(st.just(0.0), st.floats(1.0, 8.0)))
    spec = MapSpec("intersection", {"angles": angles, "near": near, "width": width, "arms": arms, "major": major,
                                    "control": control, "stop_back": stop_back})
    assume(well_formed(spec.build()))
    return spec


# --- merges and diverges ---------------------------------------------------------------------------------------


def build_ramps(heading: float, lanes: int, width: float, ramps: list[tuple[str, float, float, float]],
                yield_ramps: bool):
    """A straight road with on- and off-ramps on its right.

    :param heading: the road's direction, radians.
    :param lanes: 1-2 side-by-side lanes.
    :param width: lane width, metres.
    :param ramps: in order along the road, (``on`` or ``off``, metres from the previous one (the first: from the
        road's start), ramp length, lateral distance of its far end from the road's right lane), metres.
    :param yield_ramps: each on-ramp yields to the road lanelet it merges with (``right_of_way``).
    """
    b = _MapBuilder(speed_limit="50kmh")
    d = _unit(heading)
    n = _left(d)
    origin = CENTRE - 40.0 * d
    stations = list(np.cumsum([gap for _, gap, _, _ in ramps]))
    cuts = [0.0, *stations, stations[-1] + 30.0]
    road = []
    for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
        axis = _straight(origin + s0 * d, origin + s1 * d)
        lines = [b.line(axis + j * width * n, *(("curbstone", "low") if j in (0, lanes) else ("line_thin", "solid")))
                 for j in range(lanes + 1)]
        road.append([b.lanelet(lines[i + 1], lines[i], axis + (i + 0.5) * width * n) for i in range(lanes)])
    for k, ((kind, _gap, length, lateral), s) in enumerate(zip(ramps, stations, strict=True)):
        at = origin + s * d + 0.5 * width * n
        if kind == "on":
            far = at - length * d - lateral * n
            ramp = _lane(b, _bezier(far, d, at, d, 0.4 * length, 0.4 * length), width, d, d)
            if yield_ramps:
                b.right_of_way([road[k][0]], [ramp], None)
        else:
            far = at + length * d - lateral * n
            _lane(b, _bezier(at, d, far, d, 0.4 * length, 0.4 * length), width, d, d)
    return b.map


@st.composite
def ramps(draw: st.DrawFn) -> MapSpec:
    """Roads of 1-2 lanes with 2-4 ramps, on and off in turn, 1-8 m apart."""
    count = draw(st.integers(2, 4))
    first = draw(st.sampled_from(["on", "off"]))
    kinds = [first if k % 2 == 0 else ("off" if first == "on" else "on") for k in range(count)]
    specs = []
    for k, kind in enumerate(kinds):
        gap = 30.0 if k == 0 else draw(st.floats(1.0, 8.0))
        specs.append((kind, gap, draw(st.floats(12.0, 25.0)), draw(st.floats(4.0, 8.0))))
    spec = MapSpec("ramps", {
        "heading": draw(st.floats(-math.pi, math.pi)), "lanes": draw(st.integers(1, 2)),
        "width": draw(st.floats(3.0, 4.0)), "ramps": specs,
        "yield_ramps": draw(st.booleans()),
    })
    assume(well_formed(spec.build()))
    return spec


BUILDERS: dict[str, Callable[..., Any]] = {
    "roundabout": build_roundabout, "intersection": build_intersection, "ramps": build_ramps,
}
