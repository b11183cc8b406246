"""Shared pieces of the bad-input tests: per-example deadline, one-line error checks, a TOML writer, the tally of
generated inputs tried and passed (printed at the end of the pytest run), track-file rows with their physical
values (and values beyond them), and Lanelet2 maps."""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import threading
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from hctrl_sumo.dataset.bounds import (
    MAX_ABS_POSITION_M,
    MAX_ABS_PSI_RAD,
    MAX_SPEED_M_S,
    PEDESTRIAN_SIZE_M,
    PEDESTRIAN_TYPE,
    VEHICLE_SIZE_M,
    Extent,
)
from hctrl_sumo.errors import HctrlError


class Hang(BaseException):
    """An example ran past its deadline (a BaseException, so no ``except Exception`` in the code swallows it)."""


@contextlib.contextmanager
def deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` if the block runs longer than ``seconds`` (SIGALRM; main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _fire(signum: int, frame: Any) -> None:
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, _fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def assert_one_line(exc: BaseException, *names: str | Path, kind: type[HctrlError] = HctrlError) -> str:
    """``exc`` is a ``kind`` whose message is one non-empty line containing every one of ``names``."""
    assert isinstance(exc, kind), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert msg.strip() and "\n" not in msg and "\r" not in msg, repr(msg)
    for name in names:
        assert str(name) in msg, f"{name!r} not in {msg!r}"
    return msg


def tree_snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes), to check that a failed command changed nothing."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- TOML ------------------------------------------------------------------------------------------------------

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else toml_value(key)


def toml_value(value: Any) -> str:
    """One TOML value (inline tables for dicts inside arrays); floats may be nan or inf."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value)  # 'inf', '-inf' and every finite repr are valid TOML floats
    if isinstance(value, str):
        # JSON escapes are TOML escapes, except that TOML also wants DEL escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def toml_dumps(data: dict[str, Any], prefix: tuple[str, ...] = ()) -> str:
    """``data`` as a TOML document: scalars and arrays first, then one ``[table]`` per nested dict."""
    lines = [f"[{'.'.join(toml_key(k) for k in prefix)}]"] if prefix else []
    tables = []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{toml_key(key)} = {toml_value(value)}")
    text = "\n".join(lines) + "\n" if lines else ""
    for key, value in tables:
        text += "\n" + toml_dumps(value, (*prefix, key))
    return text


# --- tally of generated inputs ---------------------------------------------------------------------------------

_TALLY: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])


@contextlib.contextmanager
def tally(component: str, test: str) -> Iterator[None]:
    """Count one generated input of ``component`` as tried, and as passed when the block ends without error."""
    counts = _TALLY[(component, test)]
    counts[0] += 1
    yield
    counts[1] += 1


class TallyReport:
    """Prints the tally in pytest's terminal summary (``conftest.py`` registers it for every run)."""

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        if not _TALLY:
            return
        terminalreporter.section("generated bad inputs: tried / passed")
        per_component: dict[str, list[int]] = defaultdict(lambda: [0, 0])
        for (component, test), (tried, passed) in sorted(_TALLY.items()):
            terminalreporter.write_line(f"{component:8s} {test:55s} {tried:6d} tried {passed:6d} passed")
            per_component[component][0] += tried
            per_component[component][1] += passed
        for component, (tried, passed) in sorted(per_component.items()):
            terminalreporter.write_line(f"{component:8s} {'(all)':55s} {tried:6d} tried {passed:6d} passed")


# --- INTERACTION track files ---------------------------------------------------------------------------------

TRACK_FLOATS = ("x", "y", "vx", "vy", "psi_rad", "length", "width")
"""The float columns of a vehicle track file, in order (a pedestrian file has the first four)."""


@dataclass
class Row:
    """One row of a vehicle track file (``values`` in :data:`TRACK_FLOATS` order); its timestamp follows the frame."""

    track_id: int
    frame_id: int
    agent_type: str
    values: tuple[float, ...]

    def cells(self, pedestrian: bool = False) -> list[str]:
        values = self.values[:4] if pedestrian else self.values
        return [str(self.track_id), str(self.frame_id), str(self.frame_id * 100), self.agent_type,
                *[repr(v) for v in values]]

    def text(self, pedestrian: bool = False) -> str:
        return ",".join(self.cells(pedestrian))


agent_types = st.one_of(
    st.sampled_from(["car", "truck", "bus", PEDESTRIAN_TYPE, "motorcycle"]),
    st.text(st.characters(blacklist_characters=',"\r\n\x00', blacklist_categories=("Cs",)), min_size=1,
            max_size=10).filter(lambda s: s not in ("nan", "NaN", "NA", "null")),
)


def size_bounds(agent: str) -> dict[str, tuple[float, float]]:
    """The length and width range (m) of ``agent``'s rows."""
    return PEDESTRIAN_SIZE_M if agent == PEDESTRIAN_TYPE else VEHICLE_SIZE_M


@st.composite
def physical_values(draw: st.DrawFn, agent: str, extent: Extent | None = None) -> tuple[float, ...]:
    """x, y, vx, vy, psi_rad, length, width, each inside its physical range (edges included), psi in (-pi, pi].

    :param extent: the map's bounding box, which positions stay inside (default: anywhere a projected frame holds).
    """
    lo = (-MAX_ABS_POSITION_M,) * 2 if extent is None else extent[:2]
    hi = (MAX_ABS_POSITION_M,) * 2 if extent is None else extent[2:]
    x, y = (draw(st.floats(lo[k], hi[k])) for k in range(2))
    vx = draw(st.floats(-MAX_SPEED_M_S, MAX_SPEED_M_S))
    v_max = math.sqrt(max(MAX_SPEED_M_S**2 - vx**2, 0.0)) * (1.0 - 1e-9)  # hypot(vx, vy) stays <= 70 when rounded
    vy = draw(st.floats(-v_max, v_max))
    psi = draw(st.floats(-math.pi, math.pi, exclude_min=True))
    size = size_bounds(agent)
    return x, y, vx, vy, psi, draw(st.floats(*size["length"])), draw(st.floats(*size["width"]))


@st.composite
def recordings(draw: st.DrawFn, min_tracks: int = 1, extent: Extent | None = None) -> list[Row]:
    """Valid rows with physical values, sorted by (track_id, frame_id): 1-4 tracks of 1-6 consecutive frames."""
    ids = draw(st.lists(st.integers(0, 2**53), min_size=min_tracks, max_size=4, unique=True))
    rows = []
    for tid in sorted(ids):
        first = draw(st.integers(0, 10**6))
        agent = draw(agent_types)
        for f in range(first, first + draw(st.integers(1, 6))):
            rows.append(Row(tid, f, agent, draw(physical_values(agent, extent))))
    return rows


def _beyond(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Finite floats below ``lo`` or above ``hi``."""
    return st.one_of(st.floats(max_value=lo, exclude_max=True, allow_infinity=False),
                     st.floats(min_value=hi, exclude_min=True, allow_infinity=False))


@st.composite
def out_of_range(draw: st.DrawFn, row: Row, sized: bool = True) -> tuple[tuple[float, ...], tuple[str, ...], str]:
    """``row``'s values with one (or, for a speed, two) finite but unphysical: ``(values, columns it may be
    named by, text naming the range)``; ``sized=False`` (a pedestrian file) draws position and speed only."""
    values = list(row.values)
    what = draw(st.sampled_from(["position", "speed", "psi_rad", "length", "width"] if sized else
                                ["position", "speed"]))
    if what == "position":
        k = draw(st.integers(0, 1))
        values[k] = draw(_beyond(-MAX_ABS_POSITION_M, MAX_ABS_POSITION_M))
        return tuple(values), (TRACK_FLOATS[k],), f"{-MAX_ABS_POSITION_M:g} to {MAX_ABS_POSITION_M:g} m"
    if what == "speed":
        speed = draw(st.floats(MAX_SPEED_M_S * (1 + 1e-9), 1e300))
        heading = draw(st.floats(-math.pi, math.pi))
        values[2], values[3] = speed * math.cos(heading), speed * math.sin(heading)
        return tuple(values), ("vx", "vy"), f"above {MAX_SPEED_M_S:g} m/s"
    if what == "psi_rad":
        values[4] = draw(_beyond(-MAX_ABS_PSI_RAD, MAX_ABS_PSI_RAD))
        return tuple(values), ("psi_rad",), "-8 pi to 8 pi rad"
    lo, hi = size_bounds(row.agent_type)[what]
    values[TRACK_FLOATS.index(what)] = draw(st.one_of(st.just(-4.8), st.just(0.0), _beyond(lo, hi)))
    return tuple(values), (what,), f"{lo:g} to {hi:g} m"


# --- Lanelet2 OSM maps -----------------------------------------------------------------------------------------

DEG_PER_M = 1.0 / 111_320.0
"""Degrees of latitude (and of longitude at the equator) per metre, near the map origin (0, 0)."""


class OsmMap:
    """A Lanelet2 OSM document as plain dicts, so that tests can break any part of it.

    :param nodes: id -> (lat, lon), numbers or any text.
    :param ways: id -> (node ids, tags).
    :param relations: id -> (members as (type, ref, role), tags).
    """

    def __init__(self) -> None:
        self.nodes: dict[int, tuple[Any, Any]] = {}
        self.ways: dict[int, tuple[list[int], dict[str, str]]] = {}
        self.relations: dict[int, tuple[list[tuple[str, int, str]], dict[str, str]]] = {}

    def copy(self) -> OsmMap:
        other = OsmMap()
        other.nodes = dict(self.nodes)
        other.ways = {k: (list(v[0]), dict(v[1])) for k, v in self.ways.items()}
        other.relations = {k: (list(v[0]), dict(v[1])) for k, v in self.relations.items()}
        return other

    def node(self, x_m: float, y_m: float) -> int:
        nid = 1000 + len(self.nodes)
        self.nodes[nid] = (y_m * DEG_PER_M, x_m * DEG_PER_M)
        return nid

    def way(self, nodes: list[int], kind: str) -> int:
        wid = 5000 + len(self.ways)
        self.ways[wid] = (nodes, {"type": kind, "subtype": "solid"} if kind == "line_thin" else {"type": kind})
        return wid

    def lanelet(self, left: int, right: int) -> int:
        rid = 9000 + len(self.relations)
        self.relations[rid] = ([("way", left, "left"), ("way", right, "right")],
                               {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes"})
        return rid

    @property
    def lanelets(self) -> list[int]:
        return [k for k, (_, tags) in self.relations.items() if tags.get("type") == "lanelet"]

    def text(self) -> str:
        def attr(v: Any) -> str:
            if isinstance(v, float):
                return repr(float(v))
            return str(v).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")

        out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="hctrl-tests">']
        for nid, (lat, lon) in self.nodes.items():
            out.append(f'  <node id="{nid}" visible="true" version="1" lat="{attr(lat)}" lon="{attr(lon)}"/>')
        for wid, (nds, tags) in self.ways.items():
            out.append(f'  <way id="{wid}" visible="true" version="1">')
            out += [f'    <nd ref="{n}"/>' for n in nds]
            out += [f'    <tag k="{attr(k)}" v="{attr(v)}"/>' for k, v in tags.items()]
            out.append("  </way>")
        for rid, (members, tags) in self.relations.items():
            out.append(f'  <relation id="{rid}" visible="true" version="1">')
            out += [f'    <member type="{t}" ref="{r}" role="{attr(role)}"/>' for t, r, role in members]
            out += [f'    <tag k="{attr(k)}" v="{attr(v)}"/>' for k, v in tags.items()]
            out.append("  </relation>")
        out.append("</osm>")
        return "\n".join(out) + "\n"


def chain_map(centre: list[tuple[float, float]], widths: list[float], splits: list[int]) -> OsmMap:
    """Lanelets following the polyline ``centre`` (m), cut at the vertex indices ``splits``, each successor
    sharing its predecessor's end nodes; ``widths[i]`` is the width at vertex i."""
    c = np.asarray(centre, dtype=float)
    d = np.gradient(c, axis=0)
    n = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    normal = np.column_stack((-n[:, 1], n[:, 0]))
    w = np.asarray(widths, dtype=float)[:, None] / 2.0
    osm = OsmMap()
    left = [osm.node(*p) for p in c + w * normal]
    right = [osm.node(*p) for p in c - w * normal]
    cuts = [0, *sorted(set(s for s in splits if 0 < s < len(c) - 1)), len(c) - 1]
    for a, b in zip(cuts[:-1], cuts[1:]):
        osm.lanelet(osm.way(left[a : b + 1], "line_thin"), osm.way(right[a : b + 1], "curbstone"))
    return osm
