"""Bad track files, generated: each malformed, truncated or extreme file gives one TrackFileError line naming the
file, the line and (where there is one) the column, within a second; valid files, however extreme their numbers,
load exactly; write_tracks refuses what would not read back and leaves nothing behind."""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hctrl_sumo.dataset.tracks import MAX_FRAMES, VEHICLE_COLUMNS, load_tracks
from hctrl_sumo.dataset.writer import tracks_from_rows, write_tracks
from hctrl_sumo.errors import HctrlError, OutputError, TrackFileError
from strategies import assert_one_line, deadline, report_tally, tally, tree_snapshot  # noqa: F401

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAME = "vehicle_tracks_000.csv"
HEADER = ",".join(VEHICLE_COLUMNS)
NUMERIC = [c for c in VEHICLE_COLUMNS if c != "agent_type"]
FLOATS = ["x", "y", "vx", "vy", "psi_rad", "length", "width"]


@pytest.fixture(autouse=True, scope="module")
def _report(report_tally: None) -> None:  # noqa: F811
    """Print how many generated track files were tried and passed."""


@dataclass
class Row:
    track_id: int
    frame_id: int
    agent_type: str
    values: tuple[float, ...]  # x, y, vx, vy, psi_rad, length, width

    def cells(self) -> list[str]:
        return [str(self.track_id), str(self.frame_id), str(self.frame_id * 100), self.agent_type,
                *[repr(v) for v in self.values]]

    def text(self) -> str:
        return ",".join(self.cells())


_finite = st.floats(allow_nan=False, allow_infinity=False)
_agent = st.one_of(
    st.sampled_from(["car", "truck", "bus", "pedestrian/bicycle", "motorcycle"]),
    st.text(st.characters(blacklist_characters=',"\r\n\x00', blacklist_categories=("Cs",)), min_size=1,
            max_size=10).filter(lambda s: s not in ("nan", "NaN", "NA", "null")),
)


@st.composite
def recordings(draw: st.DrawFn, min_tracks: int = 1) -> list[Row]:
    """Valid rows, sorted by (track_id, frame_id): 1-4 tracks of 1-6 consecutive frames each."""
    ids = draw(st.lists(st.integers(0, 2**53), min_size=min_tracks, max_size=4, unique=True))
    rows = []
    for tid in sorted(ids):
        first = draw(st.integers(0, 10**6))
        agent = draw(_agent)
        for f in range(first, first + draw(st.integers(1, 6))):
            rows.append(Row(tid, f, agent, tuple(draw(_finite) for _ in FLOATS)))
    return rows


def _file(lines: list[str] | bytes, newline: str = "\n") -> bytes:
    if isinstance(lines, bytes):
        return lines
    return (newline.join(lines) + newline).encode("utf-8")


def _expect(test: str, content: bytes, line: int | None, column: str | None, *words: str) -> None:
    """Loading ``content`` raises one line ``FILE: line L, column C: ...`` within a second."""
    with tempfile.TemporaryDirectory() as d, tally("tracks", test):
        path = Path(d) / NAME
        path.write_bytes(content)
        with deadline(1.0), pytest.raises(HctrlError) as info:
            load_tracks(path)
        msg = assert_one_line(info.value, path, *words, kind=TrackFileError)
        if line is not None:
            where = f"{path}: line {line}" + (f", column {column}:" if column else "")
            assert msg.startswith(where), (where, msg)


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
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    column = data.draw(st.sampled_from(NUMERIC), label="column")
    integer = column in ("track_id", "frame_id", "timestamp_ms")
    bad = data.draw(st.one_of(
        _na, _junk,
        st.sampled_from(["1.5", "-0.25", "1e20", "99999999999999999999999", "-1e300"]) if integer else _non_finite,
    ), label="value")
    cells = rows[r].cells()
    cells[VEHICLE_COLUMNS.index(column)] = bad
    lines = [HEADER, *[x.text() for x in rows]]
    lines[r + 1] = ",".join(cells)
    _expect("bad cell", _file(lines), r + 2, column)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_timestamp_that_disagrees_with_the_frame(rows: list[Row], data: st.DataObject) -> None:
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    column = data.draw(st.sampled_from(["frame_id", "timestamp_ms"]), label="column")
    cells = rows[r].cells()
    i = VEHICLE_COLUMNS.index(column)
    shift = data.draw(st.integers(-(10**6), 10**6).filter(lambda k: k != 0), label="shift")
    cells[i] = str(int(cells[i]) + shift)
    lines = [HEADER, *[x.text() for x in rows]]
    lines[r + 1] = ",".join(cells)
    _expect("timestamp", _file(lines), r + 2, "timestamp_ms", "disagrees")


# --- broken structure ------------------------------------------------------------------------------------------


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_truncated_last_row(rows: list[Row], data: st.DataObject) -> None:
    """Cut anywhere before the last row's last comma: that line is named, with the column whose text was cut
    into something that is no number, else the first column it lost."""
    last = rows[-1].text()
    cut = data.draw(st.integers(1, last.rindex(",")), label="cut")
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
    how = data.draw(st.sampled_from(["drop", "rename", "swap", "duplicate", "extra", "upper"]), label="how")
    i = data.draw(st.integers(0, len(cols) - 1), label="at")
    if how == "drop":
        del cols[i]
    elif how == "rename":
        cols[i] = data.draw(st.text(st.characters(blacklist_characters=',\r\n', blacklist_categories=("Cs",)),
                                    max_size=10).filter(lambda s: s.strip() != cols[i]), label="name")
    elif how == "swap":
        j = data.draw(st.integers(0, len(cols) - 1).filter(lambda j: j != i), label="with")
        cols[i], cols[j] = cols[j], cols[i]
    elif how == "duplicate":
        cols.insert(i, cols[i])
    elif how == "extra":
        cols.insert(i, data.draw(st.sampled_from(["id", "ele", "speed", "a"]), label="extra"))
    else:
        cols[i] = cols[i].upper()
    _expect("header", _file([",".join(cols), *[x.text() for x in rows]]), 1, None)


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_non_utf8_bytes_name_their_line(rows: list[Row], data: st.DataObject) -> None:
    lines = [HEADER, *[x.text() for x in rows]]
    k = data.draw(st.integers(0, len(lines) - 1), label="line index")
    at = data.draw(st.integers(0, len(lines[k])), label="at")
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
    if multi and data.draw(st.booleans(), label="gap"):
        i = data.draw(st.sampled_from(multi), label="removed")
        del lines[i]
        _expect("frame gap", _file([HEADER, *lines]), i + 2, "frame_id", "gap")
        return
    r = data.draw(st.integers(0, len(rows) - 1), label="duplicated")
    q = data.draw(st.integers(0, len(rows)), label="inserted at")
    lines.insert(q, lines[r])
    later = r + 1 if q <= r else q
    _expect("duplicate row", _file([HEADER, *lines]), later + 2, "frame_id", "repeats")


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_extra_or_blank_or_quoted(rows: list[Row], data: st.DataObject) -> None:
    lines = [x.text() for x in rows]
    how = data.draw(st.sampled_from(["extra field", "blank line", "quote"]), label="how")
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    if how == "extra field":
        lines[r] += "," + data.draw(st.sampled_from(["", "1", "x", "1.0,2.0"]), label="extra")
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
    how = data.draw(st.sampled_from(["huge id", "span"]), label="how")
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    tid = rows[r].track_id
    if how == "huge id":
        big = data.draw(st.sampled_from([2**53 + 2, 2**63, 10**20, -(2**60)]), label="id")
        for x in rows:
            if x.track_id == tid:
                x.track_id = big
        first = next(i for i, x in enumerate(rows) if x.track_id == big)
        _expect("huge id", _file([HEADER, *[x.text() for x in rows]]), first + 2, "track_id", "out of range")
        return
    shift = data.draw(st.integers(MAX_FRAMES + 2 * 10**6, 2**40), label="shift")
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
def test_written_tracks_read_back(rows: list[Row], decimals: int | None) -> None:
    with tempfile.TemporaryDirectory() as d, tally("tracks", "write, read back"):
        path = Path(d) / "out" / NAME
        t = _tracks(rows, path)
        with deadline(1.0):
            write_tracks(path, t, decimals=decimals)
            back = load_tracks(path)
        assert back.track_id.tolist() == t.track_id.tolist() and back.frame_id.tolist() == t.frame_id.tolist()
        for name in FLOATS:
            a, b = getattr(t, name), getattr(back, name)
            if decimals is None:
                assert b.tolist() == a.tolist(), name
            else:
                assert np.all(np.abs(b - a) <= np.maximum(0.5 * 10.0**-decimals, np.abs(a) * 1e-15)), name


@SETTINGS
@given(rows=recordings(), data=st.data())
def test_write_refuses_what_would_not_read_back(rows: list[Row], data: st.DataObject) -> None:
    how = data.draw(st.sampled_from(["non-finite", "agent", "repeat", "empty"]), label="how")
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    if how == "non-finite":
        j = data.draw(st.integers(0, len(FLOATS) - 1), label="column")
        values = list(rows[r].values)
        values[j] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]), label="value")
        rows[r].values = tuple(values)
    elif how == "agent":
        rows[r].agent_type = data.draw(st.one_of(
            # (an embedded NUL: numpy's str arrays drop trailing ones, so a Tracks never holds those)
            st.sampled_from(["", "nan", "NA", "null", "a,b", 'say "hi"', "two\nlines", "cr\r", "nu\x00l", "\ud800"]),
            st.text(max_size=3).map(lambda s: s + ","),
        ), label="agent")
        for x in rows:
            if x.track_id == rows[r].track_id:
                x.agent_type = rows[r].agent_type
    elif how == "repeat":
        rows.insert(r, Row(rows[r].track_id, rows[r].frame_id, rows[r].agent_type, rows[r].values))
    with tempfile.TemporaryDirectory() as d, tally("tracks", "write refuses"):
        folder = Path(d)
        path = folder / NAME
        keep = data.draw(st.booleans(), label="existing file")
        if keep:
            path.write_text("old contents\n")
        before = tree_snapshot(folder)
        t = _tracks(rows, path) if how != "empty" else _tracks(rows, path).select_frames(-2, -1)
        with deadline(1.0), pytest.raises(HctrlError) as info:
            write_tracks(path, t)
        assert_one_line(info.value, path, kind=TrackFileError)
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


def test_rounding_keeps_huge_values_finite(tmp_path: Path) -> None:
    """decimals=3 used to round 1e308 through 1e311 = inf, writing a file that did not read back."""
    t = tracks_from_rows("x.csv", [1], [1], ["car"], [1e308], [1e20], [-1e-4], [0.0], [0.0], [4.5], [1.8])
    write_tracks(tmp_path / NAME, t, decimals=3)
    back = load_tracks(tmp_path / NAME)
    assert (back.x[0], back.y[0], back.vx[0]) == (1e308, 1e20, 0.0)
