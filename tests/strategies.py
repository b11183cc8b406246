"""Shared pieces of the bad-input tests: per-example deadline, one-line error checks, a TOML writer, and the
tally of generated inputs tried and passed (printed at the end of the pytest run)."""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import threading
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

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


class _TallyReport:
    """Prints the tally in pytest's terminal summary (registered once by :func:`report_tally`)."""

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


@pytest.fixture(scope="session", autouse=False)
def report_tally(pytestconfig: pytest.Config) -> None:
    """Use (autouse in a module) to have the tally printed at the end of the run."""
    if not pytestconfig.pluginmanager.has_plugin("bad-input-tally"):
        pytestconfig.pluginmanager.register(_TallyReport(), "bad-input-tally")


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
