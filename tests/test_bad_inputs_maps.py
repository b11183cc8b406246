"""Bad Lanelet2 maps, generated: missing nodes, ways and boundaries, truncated XML, random bytes, unusable
coordinates give one MapError line naming the file, and the converter writes nothing; odd but well-formed maps
either convert completely or fail the same way; none hangs."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hctrl_sumo.errors import HctrlError, MapError
from hctrl_sumo.maps.convert import convert_map
from hctrl_sumo.maps.lanelet_map import MAX_LANELET_LENGTH_M, load_map
from hctrl_sumo.maps.sumo_geometry import point_segment_distances, points_in_polygon
from strategies import (  # noqa: F401
    DEG_PER_M,
    OsmMap,
    assert_one_line,
    chain_map,
    deadline,
    tally,
    tree_snapshot,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CONVERT = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def chains(draw: st.DrawFn) -> OsmMap:
    """1-3 consecutive lanelets along a random smooth curve, 8-120 m long, 2.5-4.5 m wide."""
    n = draw(st.integers(2, 8))
    length = draw(st.floats(8.0, 120.0))
    heading = draw(st.floats(-math.pi, math.pi))
    bend = draw(st.floats(-0.03, 0.03))
    x0, y0 = draw(st.floats(-500, 500)), draw(st.floats(-500, 500))
    s = np.linspace(0.0, length, n)
    psi = heading + bend * s
    ds = np.diff(s, prepend=0.0)
    centre = np.column_stack((x0 + np.cumsum(ds * np.cos(psi)), y0 + np.cumsum(ds * np.sin(psi))))
    widths = draw(st.lists(st.floats(2.5, 4.5), min_size=n, max_size=n))
    splits = draw(st.lists(st.integers(1, n - 2), max_size=2)) if n > 2 else []
    return chain_map(centre.tolist(), widths, splits)


def _expect_map_error(test: str, text: str | bytes, *words: str) -> None:
    """load_map and convert_map both raise one MapError line naming the file; convert writes nothing."""
    with tempfile.TemporaryDirectory() as d, tally("maps", test):
        folder = Path(d)
        path = folder / "broken.osm"
        path.write_bytes(text.encode() if isinstance(text, str) else text)
        before = tree_snapshot(folder)
        with deadline(5.0), pytest.raises(HctrlError) as info:
            load_map(path)
        assert_one_line(info.value, path, *words, kind=MapError)
        with deadline(5.0), pytest.raises(HctrlError) as info:
            convert_map(path, folder / "out")
        assert_one_line(info.value, path, *words, kind=MapError)
        assert tree_snapshot(folder) == before and sorted(p.name for p in folder.iterdir()) == ["broken.osm"]


def _referenced_nodes(osm: OsmMap) -> list[int]:
    return sorted({n for nds, _ in osm.ways.values() for n in nds})


@SETTINGS
@given(osm=chains(), data=st.data())
def test_missing_parts_are_named(osm: OsmMap, data: st.DataObject) -> None:
    how = data.draw(st.sampled_from(["node", "way", "role", "one point", "no lanelets", "regulatory ref"]))
    if how == "node":
        del osm.nodes[data.draw(st.sampled_from(_referenced_nodes(osm)))]
        words: tuple[str, ...] = ("nonexisting points",)
    elif how == "way":
        del osm.ways[data.draw(st.sampled_from(sorted(osm.ways)))]
        words = ("nonexistent member",)
    elif how == "role":
        rid = data.draw(st.sampled_from(osm.lanelets))
        role = data.draw(st.sampled_from(["left", "right"]))
        osm.relations[rid][0][:] = [m for m in osm.relations[rid][0] if m[2] != role]
        words = (f"{role} border",)
    elif how == "one point":
        wid = data.draw(st.sampled_from(sorted(osm.ways)))
        del osm.ways[wid][0][1:]
        words = ("fewer than 2 points",)
    elif how == "no lanelets":
        osm.relations.clear()
        words = ("no lanelets",)
    else:
        osm.relations[99999] = ([("relation", 424242, "refers"), ("lanelet", osm.lanelets[0], "yield")],
                                {"type": "regulatory_element", "subtype": "right_of_way"})
        words = ("424242",)
    _expect_map_error(f"missing {how}", osm.text(), *words)


_not_a_number = st.one_of(
    st.sampled_from(["", "abc", "1.0.0", "0,5", "nan", "inf", "-inf", "1e400", "0x10", "--1"]),
    st.text(st.characters(blacklist_categories=("Cs", "Cc")), min_size=1, max_size=6).filter(
        lambda s: not _is_number(s)),
)


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


@SETTINGS
@given(osm=chains(), data=st.data())
def test_unusable_coordinates_are_named(osm: OsmMap, data: st.DataObject) -> None:
    nid = data.draw(st.sampled_from(_referenced_nodes(osm)))
    lat, lon = osm.nodes[nid]
    how = data.draw(st.sampled_from(["not a number", "latitude", "longitude", "far away"]))
    if how == "not a number":
        value = data.draw(_not_a_number)
        osm.nodes[nid] = (value, lon) if data.draw(st.booleans()) else (lat, value)
    elif how == "latitude":
        osm.nodes[nid] = (data.draw(st.floats(90.0, 1e300, exclude_min=True) | st.floats(-1e300, -90.0,
                                                                                        exclude_max=True)), lon)
    elif how == "longitude":  # UTM zone 31 of the origin reaches 60 degrees either side of 3 E
        osm.nodes[nid] = (lat, data.draw(st.floats(63.5, 1e300) | st.floats(-1e300, -57.5)))
    else:  # valid coordinates, but the boundary becomes longer than any lanelet
        far = data.draw(st.floats(1.2 * MAX_LANELET_LENGTH_M, 3e5)) * DEG_PER_M
        osm.nodes[nid] = (lat + far, lon)
    _expect_map_error(f"coordinates: {how}", osm.text(), "km long" if how == "far away" else "")


@SETTINGS
@given(osm=chains(), data=st.data())
def test_truncated_or_damaged_xml(osm: OsmMap, data: st.DataObject) -> None:
    text = osm.text()
    how = data.draw(st.sampled_from(["truncate", "random bytes", "not xml", "empty", "wrong root"]))
    if how == "truncate":
        raw: str | bytes = text[: data.draw(st.integers(0, text.rindex("</osm>")))]
    elif how == "random bytes":
        raw = data.draw(st.binary(min_size=0, max_size=500))
    elif how == "not xml":
        raw = data.draw(st.text(max_size=80).filter(lambda s: "<" not in s))
    elif how == "empty":
        raw = data.draw(st.sampled_from(["", "\n", '<?xml version="1.0"?>\n', "<osm/>", "<osm></osm>"]))
    else:
        raw = text.replace("<osm ", "<map ").replace("</osm>", "</map>")
    _expect_map_error(f"xml: {how}", raw)


# --- odd but well-formed maps: convert fully, or fail cleanly --------------------------------------------------


@st.composite
def odd_maps(draw: st.DrawFn) -> OsmMap:
    osm = draw(chains())
    how = draw(st.sampled_from(["as is", "zero width", "reversed left", "swapped", "twin", "repeated node",
                                "tiny", "crossing", "far east"]))
    first = osm.lanelets[0]
    (left_ref, right_ref) = (osm.relations[first][0][0][1], osm.relations[first][0][1][1])
    if how == "zero width":
        osm.ways[left_ref] = (list(osm.ways[right_ref][0]), osm.ways[left_ref][1])
    elif how == "reversed left":
        osm.ways[left_ref][0].reverse()
    elif how == "swapped":
        members = osm.relations[first][0]
        members[:] = [(t, r, {"left": "right", "right": "left"}[role]) for t, r, role in members]
    elif how == "twin":
        osm.lanelet(left_ref, right_ref)
    elif how == "repeated node":
        nds = osm.ways[right_ref][0]
        nds.insert(1, nds[0])
    elif how == "tiny":
        scale = draw(st.floats(1e-4, 1e-2))
        osm.nodes = {k: (lat * scale, lon * scale) for k, (lat, lon) in osm.nodes.items()}
    elif how == "crossing":
        other = draw(chains())
        offset = 1000 + 10 * len(osm.nodes)
        for nid, ll in other.nodes.items():
            osm.nodes[nid + offset] = ll
        for wid, (nds, tags) in other.ways.items():
            osm.ways[wid + offset] = ([n + offset for n in nds], tags)
        for rid, (members, tags) in other.relations.items():
            osm.relations[rid + offset] = ([(t, r + offset, role) for t, r, role in members], tags)
    elif how == "far east":
        shift = draw(st.floats(-50.0, 50.0))
        osm.nodes = {k: (lat, lon + shift) for k, (lat, lon) in osm.nodes.items()}
    return osm


@CONVERT
@given(osm=odd_maps())
def test_odd_maps_convert_completely_or_fail_cleanly(osm: OsmMap) -> None:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        path = folder / "odd.osm"
        path.write_text(osm.text())
        out = folder / "out"
        try:
            with deadline(60.0):
                report = convert_map(path, out)
        except BaseException as exc:
            with tally("maps", "convert odd map: refused"):
                assert_one_line(exc, path, kind=MapError)
                assert sorted(p.name for p in folder.iterdir()) == ["odd.osm"]
            return
        _converted_completely(osm, folder, out, report)


def _converted_completely(osm: OsmMap, folder: Path, out: Path, report: Any) -> None:
    with tally("maps", "convert odd map: converted"):
        names = sorted(p.name for p in out.iterdir())
        assert names == sorted(f"odd.{x}" for x in ("con.xml", "edg.xml", "nod.xml", "net.xml", "lanes.json",
                                                    "netconvert.log"))
        assert report.lanelets == len(osm.lanelets) and report.netconvert_ok
        assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []


# --- regressions -----------------------------------------------------------------------------------------------


def test_non_numeric_latitude_is_named_not_read_as_zero(tmp_path: Path) -> None:
    osm = chain_map([(0.0, 0.0), (20.0, 0.0)], [3.0, 3.0], [])
    nid = next(iter(osm.nodes))
    osm.nodes[nid] = ("abc", osm.nodes[nid][1])
    path = tmp_path / "m.osm"
    path.write_text(osm.text())
    with pytest.raises(MapError) as info:
        load_map(path)
    assert_one_line(info.value, path, f"node {nid}: lat 'abc' is not a number", kind=MapError)


def test_lanelet_thousands_of_km_long_fails_at_once(tmp_path: Path) -> None:
    """A node misplaced by 80 degrees made one lanelet 8,900 km long and its conversion take minutes."""
    osm = chain_map([(0.0, 0.0), (20.0, 0.0)], [3.0, 3.0], [])
    nid = next(iter(osm.nodes))
    osm.nodes[nid] = (80.0, osm.nodes[nid][1])
    path = tmp_path / "m.osm"
    path.write_text(osm.text())
    with deadline(5.0), pytest.raises(MapError) as info:
        convert_map(path, tmp_path / "out")
    assert_one_line(info.value, path, "km long", kind=MapError)
    assert not (tmp_path / "out").exists()


def test_distances_on_a_finely_drawn_line_use_bounded_memory() -> None:
    """2,000 vertices and 4,000 points used to build (4000, 1999, 2) arrays, 128 MB each, several at once (9 GB
    in the conversion of a 2 km lanelet drawn every 0.5 m); in blocks the peak stays small, the result the same."""
    rng = np.random.default_rng(0)
    line = np.cumsum(rng.normal(size=(2000, 2)), axis=0)
    points = rng.normal(size=(4000, 2)) * 30.0
    tracemalloc.start()
    try:
        d = point_segment_distances(points, line)
        angle = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
        circle = 50.0 * np.column_stack((np.cos(angle), np.sin(angle)))
        inside = points_in_polygon(points, circle)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 40e6, peak
    seg_a, seg_b = line[:-1], line[1:]
    for i in rng.choice(len(points), 50, replace=False):
        p = points[i]
        t = np.clip(np.sum((p - seg_a) * (seg_b - seg_a), axis=1) / np.sum((seg_b - seg_a) ** 2, axis=1), 0, 1)
        assert d[i] == pytest.approx(np.min(np.linalg.norm(seg_a + t[:, None] * (seg_b - seg_a) - p, axis=1)))
    r = np.linalg.norm(points, axis=1)
    clear = np.abs(r - 50.0) > 0.1
    assert inside[clear].tolist() == (r[clear] < 50.0).tolist()


@st.composite
def broken_map_texts(draw: st.DrawFn) -> str | bytes:
    osm = draw(chains())
    how = draw(st.sampled_from(["node", "way", "lat", "far", "truncate", "bytes"]))
    if how == "node":
        del osm.nodes[draw(st.sampled_from(_referenced_nodes(osm)))]
    elif how == "way":
        del osm.ways[draw(st.sampled_from(sorted(osm.ways)))]
    elif how in ("lat", "far"):
        nid = draw(st.sampled_from(_referenced_nodes(osm)))
        lat, lon = osm.nodes[nid]
        osm.nodes[nid] = (draw(_not_a_number) if how == "lat" else lat + 0.5, lon)
    elif how == "truncate":
        text = osm.text()
        return text[: draw(st.integers(0, text.rindex("</osm>")))]
    else:
        return draw(st.binary(max_size=300))
    return osm.text()


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(raw=broken_map_texts())
def test_hctrl_convert_on_a_broken_map_prints_one_line(raw: str | bytes) -> None:
    """Through the real entry point: whatever lanelet2 or netconvert might print goes nowhere but that line."""
    with tempfile.TemporaryDirectory() as d, tally("maps", "hctrl convert, real process"):
        folder = Path(d)
        (folder / "m.osm").write_bytes(raw.encode() if isinstance(raw, str) else raw)
        proc = subprocess.run([sys.executable, "-m", "hctrl_sumo.cli", "convert", "m.osm", "--out", "out"],
                              cwd=folder, capture_output=True, timeout=120, check=False,
                              env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
        err = proc.stderr.decode("utf-8", "backslashreplace")
        assert proc.returncode == 2 and proc.stdout == b"", err
        assert err.count("\n") == 1 and err.startswith("hctrl: error: m.osm: ") and "Traceback" not in err, err
        assert sorted(p.name for p in folder.iterdir()) == ["m.osm"]
