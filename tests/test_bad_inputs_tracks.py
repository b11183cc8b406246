"""Bad track files, generated: each malformed, truncated, extreme or unphysical file gives one TrackFileError line
naming the file, the line and (where there is one) the column, and for a value out of its physical range that
range, within a second; valid files, anywhere inside the physical ranges, load exactly (headings outside (-pi, pi]
normalised); whatever is drawn either loads with physical values only or is refused; write_tracks refuses what
would not read back and leaves nothing behind."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hctrl_sumo.dataset.bounds import (
    MAX_ABS_POSITION_M,
    MAX_SPEED_M_S,
    POSITION_MARGIN_M,
    PEDESTRIAN_TYPE,
    Extent,
)
from hctrl_sumo.dataset.tracks import MAX_FRAMES, PEDESTRIAN_COLUMNS, PEDESTRIAN_LENGTH_M, VEHICLE_COLUMNS, load_tracks
from hctrl_sumo.dataset.writer import tracks_from_rows, write_tracks
from hctrl_sumo.errors import HctrlError, OutputError, TrackFileError
from strategies import (  # noqa: F401
    TRACK_FLOATS,
    Row,
    assert_one_line,
    deadline,
    out_of_range,
    physical_values,
    recordings,
    size_bounds,
    tally,
    tree_snapshot,
)

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAME = "vehicle_tracks_000.csv"
HEADER = ",".join(VEHICLE_COLUMNS)
NUMERIC = [c for c in VEHICLE_COLUMNS if c != "agent_type"]
FLOATS = list(TRACK_FLOATS)


def _file(lines: list[str] | bytes, newline: str = "\n") -> bytes:
    if isinstance(lines, bytes):
        return lines
    return (newline.join(lines) + newline).encode("utf-8")


def _expect(test: str, content: bytes, line: int | None, column: str | tuple[str, ...] | None, *words: str,
            name: str = NAME, extent: Extent | None = None) -> None:
    """Loading ``content`` raises one line ``FILE: line L, column C: ...`` within a second (C one of ``column``
    when that is a tuple)."""
    with tempfile.TemporaryDirectory() as d, tally("tracks", test):
        path = Path(d) / name
        path.write_bytes(content)
        with deadline(1.0), pytest.raises(HctrlError) as info:
            load_tracks(path, extent)
        msg = assert_one_line(info.value, path, *words, kind=TrackFileError)
        if line is not None:
            columns = column if isinstance(column, tuple) else (column,)
            where = [f"{path}: line {line}" + (f", column {c}:" if c else "") for c in columns]
            assert any(msg.startswith(w) for w in where), (where, msg)


# --- one bad cell --------------------------------------------------------------------------------------------

_na = st.sampled_from(["", "nan", "NaN", "NA", "null"])
_non_finite = st.sampled_from(["inf", "-inf", "1e999", "-1e400", "Infinity"])


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


_junk = st.text(st.characters(blacklist_characters=',"\r\n', blacklist_categories=("Cs",)), min_size=1,
                max_size=8).filter(lambda s: s.strip() and not _is_number(s) and "\x00" not in s)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_one_bad_cell_names_its_line_and_column(rows: list[Row], data: st.DataObject) -> None:
    r = data.draw(st.integers(0, len(rows) - 1))
    column = data.draw(st.sampled_from(NUMERIC))
    integer = column in ("track_id", "frame_id", "timestamp_ms")
    bad = data.draw(st.one_of(
        _na, _junk,
        st.sampled_from(["1.5", "-0.25", "1e20", "99999999999999999999999", "-1e300"]) if integer else _non_finite,
    ))
    cells = rows[r].cells()
    cells[VEHICLE_COLUMNS.index(column)] = bad
    lines = [HEADER, *[x.text() for x in rows]]
    lines[r + 1] = ",".join(cells)
    _expect("bad cell", _file(lines), r + 2, column)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_timestamp_that_disagrees_with_the_frame(rows: list[Row], data: st.DataObject) -> None:
    r = data.draw(st.integers(0, len(rows) - 1))
    column = data.draw(st.sampled_from(["frame_id", "timestamp_ms"]))
    cells = rows[r].cells()
    i = VEHICLE_COLUMNS.index(column)
    shift = data.draw(st.integers(-(10**6), 10**6).filter(lambda k: k != 0))
    cells[i] = str(int(cells[i]) + shift)
    lines = [HEADER, *[x.text() for x in rows]]
    lines[r + 1] = ",".join(cells)
    _expect("timestamp", _file(lines), r + 2, "timestamp_ms", "disagrees")


# --- values beyond their physical range ----------------------------------------------------------------------


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_value_out_of_physical_range_names_line_column_and_range(rows: list[Row], data: st.DataObject) -> None:
    """A negative length, a heading of 1e308 rad, a car at 1e300 km/h: one line naming the row, column and range."""
    r = data.draw(st.integers(0, len(rows) - 1))
    rows[r].values, columns, bounds = data.draw(out_of_range(rows[r]))
    _expect("out of range", _file([HEADER, *[x.text() for x in rows]]), r + 2, columns, bounds)


_extents = st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5), st.floats(1.0, 2000.0), st.floats(1.0, 2000.0)).map(
    lambda e: (e[0], e[1], e[0] + e[2], e[1] + e[3]))


@SETTINGS
@given(extent=_extents, data=st.data())
def test_positions_stay_within_a_margin_of_the_map(extent: Extent, data: st.DataObject) -> None:
    """Where the map is known, a position up to POSITION_MARGIN_M outside its extent loads, one beyond is refused
    with the extent and the margin named."""
    rows = data.draw(recordings(extent=extent))
    r = data.draw(st.integers(0, len(rows) - 1))
    k = data.draw(st.integers(0, 1))
    lo, hi = extent[k] - POSITION_MARGIN_M, extent[k + 2] + POSITION_MARGIN_M
    values = list(rows[r].values)
    inside = data.draw(st.booleans())
    values[k] = data.draw(st.floats(lo, hi) if inside else st.one_of(
        st.floats(-MAX_ABS_POSITION_M, lo, exclude_max=True), st.floats(hi, MAX_ABS_POSITION_M, exclude_min=True)))
    rows[r].values = tuple(values)
    content = _file([HEADER, *[x.text() for x in rows]])
    if not inside:
        _expect("beyond the map", content, r + 2, TRACK_FLOATS[k], f"grown by {POSITION_MARGIN_M:g} m",
                extent=extent)
        return
    with tempfile.TemporaryDirectory() as d, tally("tracks", "within the map's margin"):
        path = Path(d) / NAME
        path.write_bytes(content)
        t = load_tracks(path, extent)
        assert getattr(t, TRACK_FLOATS[k]).tolist() == [x.values[k] for x in rows]


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_headings_outside_pi_are_normalised(rows: list[Row], data: st.DataObject) -> None:
    """A heading within four turns of 0 but outside (-pi, pi] loads as the same direction inside it."""
    turns = [data.draw(st.integers(-3, 3)) for _ in rows]
    for x, k in zip(rows, turns):
        values = list(x.values)
        values[4] = values[4] + 2.0 * math.pi * k
        x.values = tuple(values)
    with tempfile.TemporaryDirectory() as d, tally("tracks", "headings normalised"):
        path = Path(d) / NAME
        path.write_bytes(_file([HEADER, *[x.text() for x in rows]]))
        psi = load_tracks(path).psi_rad
        drawn = np.array([x.values[4] for x in rows])
        assert np.all((psi > -math.pi) & (psi <= math.pi)), psi
        assert np.allclose(np.cos(psi), np.cos(drawn), atol=1e-9) and np.allclose(np.sin(psi), np.sin(drawn), atol=1e-9)
        inside = (drawn > -math.pi) & (drawn <= math.pi)
        assert psi[inside].tolist() == drawn[inside].tolist()


def _any_cell(column: str) -> st.SearchStrategy[str]:
    """Any text a cell of ``column`` may hold: physical or not, finite or not, a number or not."""
    numbers = st.floats() if column not in ("track_id", "frame_id", "timestamp_ms") else st.integers(-(10**20), 10**20)
    return st.one_of(numbers.map(repr), st.sampled_from(["", "nan", "inf", "-1e400", "x", "1e308", "-4.8", "0"]))


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_every_drawn_file_loads_physical_values_or_is_refused_in_one_line(rows: list[Row], data: st.DataObject) -> None:
    """Cells replaced by anything at all: the file is refused with one line naming it, or what loads (what the
    simulation gets) is finite and inside every physical range."""
    lines = [x.cells() for x in rows]
    for _ in range(data.draw(st.integers(1, 3))):
        r = data.draw(st.integers(0, len(rows) - 1))
        c = data.draw(st.sampled_from(NUMERIC))
        lines[r][VEHICLE_COLUMNS.index(c)] = data.draw(_any_cell(c))
    with tempfile.TemporaryDirectory() as d, tally("tracks", "anything: loads physical or refused"):
        path = Path(d) / NAME
        path.write_bytes(_file([HEADER, *[",".join(cells) for cells in lines]]))
        try:
            with deadline(1.0):
                t = load_tracks(path)
        except HctrlError as exc:
            assert_one_line(exc, path, kind=TrackFileError)
            return
        assert np.all(np.abs(np.r_[t.x, t.y]) <= MAX_ABS_POSITION_M)
        assert np.all(np.hypot(t.vx, t.vy) <= MAX_SPEED_M_S)
        assert np.all((t.psi_rad > -math.pi) & (t.psi_rad <= math.pi))
        for i, agent in enumerate(t.agent_type.tolist()):
            for name in ("length", "width"):
                lo, hi = size_bounds(agent)[name]
                assert lo <= getattr(t, name)[i] <= hi, (agent, name)
        assert np.all(t.timestamp_ms == t.frame_id * 100) and np.all(t.frame_id >= 0)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_pedestrian_files_load_and_refuse_unphysical_rows(rows: list[Row], data: st.DataObject) -> None:
    """Pedestrian files (no heading or size) load with their positions and speeds; one out of range is refused."""
    for x in rows:
        x.agent_type = PEDESTRIAN_TYPE
    header = ",".join(PEDESTRIAN_COLUMNS)
    name = "pedestrian_tracks_000.csv"
    if data.draw(st.booleans()):
        r = data.draw(st.integers(0, len(rows) - 1))
        rows[r].values, columns, bounds = data.draw(out_of_range(rows[r], sized=False))
        _expect("pedestrian out of range", _file([header, *[x.text(True) for x in rows]]), r + 2, columns, bounds,
                name=name)
        return
    with tempfile.TemporaryDirectory() as d, tally("tracks", "pedestrian file loads"):
        path = Path(d) / name
        path.write_bytes(_file([header, *[x.text(True) for x in rows]]))
        t = load_tracks(path)
        assert t.kind == "pedestrian" and t.x.tolist() == [x.values[0] for x in rows]
        assert t.vy.tolist() == [x.values[3] for x in rows]
        assert t.length.tolist() == t.width.tolist() == [PEDESTRIAN_LENGTH_M] * len(rows)


# --- broken structure ------------------------------------------------------------------------------------------


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_truncated_last_row(rows: list[Row], data: st.DataObject) -> None:
    """Cut anywhere before the last row's last comma: that line is named, with the column whose text was cut
    into something that is no number, else the first column it lost."""
    last = rows[-1].text()
    cut = data.draw(st.integers(1, last.rindex(",")))
    part = last[:cut]
    fields = part.split(",")
    k, partial = len(fields) - 1, fields[-1]
    if partial and VEHICLE_COLUMNS[k] != "agent_type" and not _is_number(partial):
        column = VEHICLE_COLUMNS[k]
    else:
        column = next(c for c in VEHICLE_COLUMNS[k if not partial else k + 1:] if c != "agent_type")
    body = _file([HEADER, *[x.text() for x in rows[:-1]]]) + part.encode()
    _expect("truncated row", body, len(rows) + 1, column)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_wrong_header_is_line_1(rows: list[Row], data: st.DataObject) -> None:
    cols = list(VEHICLE_COLUMNS)
    how = data.draw(st.sampled_from(["drop", "rename", "swap", "duplicate", "extra", "upper"]))
    i = data.draw(st.integers(0, len(cols) - 1))
    if how == "drop":
        del cols[i]
    elif how == "rename":
        cols[i] = data.draw(st.text(st.characters(blacklist_characters=',\r\n', blacklist_categories=("Cs",)),
                                    max_size=10).filter(lambda s: s.strip() != cols[i]))
    elif how == "swap":
        j = data.draw(st.integers(0, len(cols) - 1).filter(lambda j: j != i))
        cols[i], cols[j] = cols[j], cols[i]
    elif how == "duplicate":
        cols.insert(i, cols[i])
    elif how == "extra":
        cols.insert(i, data.draw(st.sampled_from(["id", "ele", "speed", "a"])))
    else:
        cols[i] = cols[i].upper()
    _expect("header", _file([",".join(cols), *[x.text() for x in rows]]), 1, None)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_non_utf8_bytes_name_their_line(rows: list[Row], data: st.DataObject) -> None:
    lines = [HEADER, *[x.text() for x in rows]]
    k = data.draw(st.integers(0, len(lines) - 1))
    at = data.draw(st.integers(0, len(lines[k])))
    junk = data.draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xe2\x82", b"\xf0\x9f\x98", b"\x80", b"\xed\xa0\x80"]))
    raw = [x.encode() for x in lines]
    raw[k] = raw[k][:at] + junk + raw[k][at:]
    _expect("non-utf8", b"\n".join(raw) + b"\n", k + 1, None, "not UTF-8")


def test_non_utf8_far_down_a_long_file() -> None:
    """Past pandas' first read buffer the bad byte is still reported as a one-line error on its own line."""
    rows = [f"1,{f},{f * 100},car,1.0,2.0,0.0,0.0,0.0,4.5,1.8" for f in range(1, 5001)]
    rows[4000] = rows[4000].replace("car", "c\xe9r")
    _expect("non-utf8", ("\n".join([HEADER, *rows]) + "\n").encode("latin-1"), 4002, None, "not UTF-8")


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_frame_gap_and_duplicate_row(rows: list[Row], data: st.DataObject) -> None:
    lines = [x.text() for x in rows]
    multi = [i for i in range(1, len(rows) - 1) if rows[i - 1].track_id == rows[i].track_id == rows[i + 1].track_id]
    if multi and data.draw(st.booleans()):
        i = data.draw(st.sampled_from(multi))
        del lines[i]
        _expect("frame gap", _file([HEADER, *lines]), i + 2, "frame_id", "gap")
        return
    r = data.draw(st.integers(0, len(rows) - 1))
    q = data.draw(st.integers(0, len(rows)))
    lines.insert(q, lines[r])
    later = r + 1 if q <= r else q
    _expect("duplicate row", _file([HEADER, *lines]), later + 2, "frame_id", "repeats")


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_extra_or_blank_or_quoted(rows: list[Row], data: st.DataObject) -> None:
    lines = [x.text() for x in rows]
    how = data.draw(st.sampled_from(["extra field", "blank line", "quote"]))
    r = data.draw(st.integers(0, len(rows) - 1))
    if how == "extra field":
        lines[r] += "," + data.draw(st.sampled_from(["", "1", "x", "1.0,2.0"]))
        _expect("extra field", _file([HEADER, *lines]), r + 2, None, "fields")
    elif how == "blank line":
        lines.insert(r, "")
        _expect("blank line", _file([HEADER, *lines]), r + 2, "track_id", "missing")
    else:
        cells = lines[r].split(",")
        cells[3] = '"' + cells[3]
        lines[r] = ",".join(cells)
        _expect("unbalanced quote", _file([HEADER, *lines]), None, None)


@SETTINGS
@given(rows=recordings(min_tracks=2), data=st.data())
def test_extreme_ids_and_frame_spans(rows: list[Row], data: st.DataObject) -> None:
    how = data.draw(st.sampled_from(["huge id", "span"]))
    r = data.draw(st.integers(0, len(rows) - 1))
    tid = rows[r].track_id
    if how == "huge id":
        big = data.draw(st.sampled_from([2**53 + 2, 2**63, 10**20, -(2**60)]))
        for x in rows:
            if x.track_id == tid:
                x.track_id = big
        first = next(i for i, x in enumerate(rows) if x.track_id == big)
        _expect("huge id", _file([HEADER, *[x.text() for x in rows]]), first + 2, "track_id", "out of range")
        return
    shift = data.draw(st.integers(MAX_FRAMES + 2 * 10**6, 2**40))
    for x in rows:
        if x.track_id == tid:
            x.frame_id += shift
    last = max(range(len(rows)), key=lambda i: (rows[i].frame_id, -i))
    _expect("frame span", _file([HEADER, *[x.text() for x in rows]]), last + 2, "frame_id", "spans fewer")


@SETTINGS
@given(content=st.one_of(
    st.binary(max_size=300),
    st.sampled_from([b"", b"\n", b"\r\n", b" ", HEADER.encode(), (HEADER + "\n").encode(), (HEADER + "\r\n").encode(),
                     b"\xef\xbb\xbf" + HEADER.encode() + b"\n1,1,100,car,1,2,3,4,5,6,7\n"]),
))
def test_empty_random_or_header_only(content: bytes) -> None:
    _expect("empty/random", content, None, None)


# --- valid files, extreme numbers -------------------------------------------------------------------------------


@SETTINGS
@given(rows=recordings(), newline=st.sampled_from(["\n", "\r\n"]), seed=st.integers(0, 2**32 - 1))
def test_valid_files_load_exactly_in_any_row_order(rows: list[Row], newline: str, seed: int) -> None:
    shuffled = list(rows)
    np.random.default_rng(seed).shuffle(shuffled)
    with tempfile.TemporaryDirectory() as d, tally("tracks", "valid, shuffled"):
        path = Path(d) / NAME
        path.write_bytes(_file([HEADER, *[x.text() for x in shuffled]], newline))
        with deadline(1.0):
            t = load_tracks(path)
        assert t.track_id.tolist() == [x.track_id for x in rows]
        assert t.frame_id.tolist() == [x.frame_id for x in rows]
        assert t.agent_type.tolist() == [x.agent_type for x in rows]
        for j, name in enumerate(FLOATS):
            assert getattr(t, name).tolist() == [x.values[j] for x in rows], name


# --- write_tracks ----------------------------------------------------------------------------------------------


def _tracks(rows: list[Row], path: Path):
    cols = list(zip(*[x.values for x in rows]))
    return tracks_from_rows(path, np.array([x.track_id for x in rows]), np.array([x.frame_id for x in rows]),
                            np.array([x.agent_type for x in rows]), *[np.array(c) for c in cols])


@SETTINGS
@given(rows=recordings(), decimals=st.sampled_from([None, 0, 3, 6]))
# a tie at the last decimal, far from 0: half a unit of the decimal, plus the read-back float's own rounding
@example(rows=[Row(0, 0, "car", (0.0, 2097152.0546875, 0.0, 0.0, 0.0, 1.0, 1.0))], decimals=6)
def test_written_tracks_read_back(rows: list[Row], decimals: int | None) -> None:
    """Written exactly, the file reads back bit for bit; rounded, within half a unit of the last decimal (headings
    as directions), or, where rounding would carry a value out of its range, the write is refused."""
    with tempfile.TemporaryDirectory() as d, tally("tracks", "write, read back"):
        path = Path(d) / "out" / NAME
        t = _tracks(rows, path)
        with deadline(1.0):
            try:
                write_tracks(path, t, decimals=decimals)
            except TrackFileError as exc:
                assert decimals is not None
                assert_one_line(exc, path, f"once rounded to {decimals} decimals")
                assert not path.parent.exists() or not list(path.parent.iterdir())
                return
            back = load_tracks(path)
        assert back.track_id.tolist() == t.track_id.tolist() and back.frame_id.tolist() == t.frame_id.tolist()
        for name in FLOATS:
            a, b = getattr(t, name), getattr(back, name)
            if name == "psi_rad":
                b = a + np.angle(np.exp(1j * (b - a)))  # the read-back direction nearest the written one
            if decimals is None:
                assert b.tolist() == a.tolist(), name
            else:
                assert np.all(np.abs(b - a) <= 0.5 * 10.0**-decimals + np.abs(a) * 1e-15 + 1e-12), name


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_write_refuses_what_would_not_read_back(rows: list[Row], data: st.DataObject) -> None:
    how = data.draw(st.sampled_from(["non-finite", "out of range", "agent", "repeat", "empty"]))
    r = data.draw(st.integers(0, len(rows) - 1))
    words: tuple[str, ...] = ()
    if how == "out of range":
        rows[r].values, _, bounds = data.draw(out_of_range(rows[r]))
        words = (bounds,)
    elif how == "non-finite":
        j = data.draw(st.integers(0, len(FLOATS) - 1))
        values = list(rows[r].values)
        values[j] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        rows[r].values = tuple(values)
    elif how == "agent":
        rows[r].agent_type = data.draw(st.one_of(
            # (an embedded NUL: numpy's str arrays drop trailing ones, so a Tracks never holds those)
            st.sampled_from(["", "nan", "NA", "null", "a,b", 'say "hi"', "two\nlines", "cr\r", "nu\x00l", "\ud800"]),
            st.text(max_size=3).map(lambda s: s + ","),
        ))
        for x in rows:
            if x.track_id == rows[r].track_id:
                x.agent_type = rows[r].agent_type
    elif how == "repeat":
        rows.insert(r, Row(rows[r].track_id, rows[r].frame_id, rows[r].agent_type, rows[r].values))
    with tempfile.TemporaryDirectory() as d, tally("tracks", "write refuses"):
        folder = Path(d)
        path = folder / NAME
        keep = data.draw(st.booleans())
        if keep:
            path.write_text("old contents\n")
        before = tree_snapshot(folder)
        t = _tracks(rows, path) if how != "empty" else _tracks(rows, path).select_frames(-2, -1)
        with deadline(1.0), pytest.raises(HctrlError) as info:
            write_tracks(path, t)
        assert_one_line(info.value, path, *words, kind=TrackFileError)
        assert tree_snapshot(folder) == before


def test_write_into_a_file_or_onto_a_folder_is_one_line(tmp_path: Path) -> None:
    t = tracks_from_rows("x.csv", [1], [1], ["car"], [1.0], [2.0], [0.0], [0.0], [0.0], [4.5], [1.8])
    (tmp_path / "afile").write_text("keep\n")
    (tmp_path / "folder").mkdir()
    before = tree_snapshot(tmp_path)
    for target in (tmp_path / "afile" / NAME, tmp_path / "afile" / "sub" / NAME, tmp_path / "folder"):
        with pytest.raises(OutputError) as info:
            write_tracks(target, t)
        assert_one_line(info.value, kind=OutputError)
    assert tree_snapshot(tmp_path) == before


def test_rounding_that_would_leave_a_range_is_refused(tmp_path: Path) -> None:
    """A 0.4 m wide car is in range, but written with 0 decimals it would read back 0 m wide: refused."""
    t = tracks_from_rows("x.csv", [1], [1], ["car"], [1.0], [2.0], [0.0], [0.0], [0.0], [4.5], [0.4])
    with pytest.raises(TrackFileError) as info:
        write_tracks(tmp_path / NAME, t, decimals=0)
    assert_one_line(info.value, tmp_path / NAME, "width 0.0 m is outside 0.3 to 6 m", "once rounded to 0 decimals")
    assert not list(tmp_path.iterdir())
    write_tracks(tmp_path / NAME, t, decimals=1)
    assert load_tracks(tmp_path / NAME).width.tolist() == [0.4]
