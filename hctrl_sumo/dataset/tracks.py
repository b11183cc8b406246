"""INTERACTION track files: reading (with validation), frame look-up, and writing in the same format.

Vehicle files (``vehicle_tracks_NNN.csv``) have the header
``track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width``; pedestrian/bicycle files
(``pedestrian_tracks_NNN.csv``) the first eight of those columns. Frames are 100 ms apart, x/y in metres in
the map's projected frame, psi in radians counter-clockwise from the x axis. Values are checked against the
physical ranges of :mod:`hctrl_sumo.dataset.bounds`; headings are normalised to (-pi, pi].

:func:`load_tracks` returns a :class:`Tracks` whose column arrays are sorted by (track_id, frame_id), with
per-track row ranges and a per-frame index so that :meth:`Tracks.frame` is a couple of array slices.
:mod:`hctrl_sumo.dataset.writer` writes them back in the same format.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hctrl_sumo.dataset.bounds import Extent, normalise_angle, out_of_range
from hctrl_sumo.errors import TrackFileError
from hctrl_sumo.fileio import check_input

FRAME_MS = 100
"""Milliseconds between two frames of an INTERACTION recording."""
FRAME_S = FRAME_MS / 1000.0

VEHICLE_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy", "psi_rad", "length", "width")
PEDESTRIAN_COLUMNS = VEHICLE_COLUMNS[:8]
INT_COLUMNS = ("track_id", "frame_id", "timestamp_ms")
FLOAT_COLUMNS = ("x", "y", "vx", "vy", "psi_rad", "length", "width")

PEDESTRIAN_LENGTH_M = 0.5
"""Footprint (length and width, m) given to agents of pedestrian files, which record no size."""

MAX_FRAMES = 10**7
"""Most frames (about 11.6 days) one track file may span: the per-frame index has an entry for each."""
MAX_INT = 2**53
"""Largest magnitude of an id, frame or timestamp: beyond it float64 (how pandas reads them) is not exact."""
NA_VALUES = ("", "nan", "NaN", "NA", "null")
"""Cell texts read as a missing value."""


@dataclass(frozen=True)
class Frame:
    """The agents present at one frame (arrays of equal length, ordered by track id).

    :param frame_id: the frame number (timestamp = frame_id * 100 ms).
    """

    frame_id: int
    track_id: np.ndarray
    agent_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    psi_rad: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def speed(self) -> np.ndarray:
        """Speed in m/s (norm of vx, vy)."""
        return np.hypot(self.vx, self.vy)


@dataclass(frozen=True, eq=False)
class Tracks:
    """All rows of one track file as column arrays sorted by (track_id, frame_id).

    Pedestrian files carry no heading or size: ``psi_rad`` is taken from the velocity (held while standing)
    and ``length``/``width`` are :data:`PEDESTRIAN_LENGTH_M`; they are written back as eight columns.

    :param path: the file read (or the target of a recording), used in messages.
    :param kind: ``"vehicle"`` or ``"pedestrian"`` (which column set the file has).
    :param track_ids: the distinct track ids, ascending; ``starts[i]:stops[i]`` are the rows of ``track_ids[i]``.
    """

    path: Path
    kind: str
    track_id: np.ndarray
    frame_id: np.ndarray
    timestamp_ms: np.ndarray
    agent_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    psi_rad: np.ndarray
    length: np.ndarray
    width: np.ndarray
    track_ids: np.ndarray = field(init=False)
    starts: np.ndarray = field(init=False)
    stops: np.ndarray = field(init=False)
    _frame_rows: np.ndarray = field(init=False, repr=False)
    _frame_starts: np.ndarray = field(init=False, repr=False)
    _frame_span: tuple[int, int] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        ids, starts = np.unique(self.track_id, return_index=True)
        stops = np.append(starts[1:], self.track_id.shape[0])
        set_ = object.__setattr__
        set_(self, "track_ids", ids)
        set_(self, "starts", starts.astype(np.int64))
        set_(self, "stops", stops.astype(np.int64))
        # Rows grouped by frame (stable, so track order is kept inside a frame): frame(i) is one slice.
        rows = np.argsort(self.frame_id, kind="stable")
        lo = int(self.frame_id.min()) if self.frame_id.size else 0
        hi = int(self.frame_id.max()) if self.frame_id.size else -1
        bounds = np.searchsorted(self.frame_id[rows], np.arange(lo, hi + 2))
        set_(self, "_frame_rows", rows)
        set_(self, "_frame_starts", bounds)
        set_(self, "_frame_span", (lo, hi) if self.frame_id.size else None)  # read at every 0.1 s step

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def first_frame(self) -> int:
        """The smallest frame id in the file."""
        return self._frame_span[0] if self._frame_span is not None else int(self.frame_id.min())

    @property
    def last_frame(self) -> int:
        """The largest frame id in the file."""
        return self._frame_span[1] if self._frame_span is not None else int(self.frame_id.max())

    def rows_at(self, frame_id: int) -> np.ndarray:
        """Row indices of the agents present at ``frame_id`` (empty outside the recording)."""
        k = int(frame_id) - self.first_frame if len(self) else -1
        if k < 0 or k + 1 >= self._frame_starts.shape[0]:
            return self._frame_rows[:0]
        return self._frame_rows[self._frame_starts[k] : self._frame_starts[k + 1]]

    def frame(self, frame_id: int) -> Frame:
        """The agents present at ``frame_id``, ordered by track id."""
        r = self.rows_at(frame_id)
        return Frame(
            int(frame_id), self.track_id[r], self.agent_type[r], self.x[r], self.y[r], self.vx[r], self.vy[r],
            self.psi_rad[r], self.length[r], self.width[r],
        )

    def track_rows(self, track_id: int) -> slice:
        """The rows of one track (a slice into the column arrays), ordered by frame."""
        i = int(np.searchsorted(self.track_ids, track_id))
        if i >= self.track_ids.shape[0] or self.track_ids[i] != track_id:
            raise KeyError(track_id)
        return slice(int(self.starts[i]), int(self.stops[i]))

    def select_frames(self, first: int, last: int) -> Tracks:
        """The rows with ``first <= frame_id <= last``, as a new :class:`Tracks` (frames keep their ids)."""
        keep = (self.frame_id >= first) & (self.frame_id <= last)
        cols = {f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self) if f.init and f.name not in ("path", "kind")}
        return Tracks(self.path, self.kind, **cols)


def _bad(path: Path, line: int, column: str, problem: str) -> TrackFileError:
    return TrackFileError(f"{path}: line {line}, column {column}: {problem}")


def _read_header(path: Path) -> tuple[str, ...]:
    with path.open("rb") as fh:
        raw = fh.readline().split(b"\r", 1)[0]  # only the first line: later bad bytes are found with their line
    try:
        first = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise TrackFileError(f"{path}: line 1: not UTF-8 text") from None
    return tuple(c.strip() for c in first.rstrip("\r\n").split(","))


def _first_undecodable_line(path: Path) -> int:
    with path.open("rb") as fh:
        for number, raw in enumerate(fh, start=1):
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError:
                return number
    return 1


def _kind_for(path: Path, header: tuple[str, ...]) -> tuple[str, tuple[str, ...]]:
    expected = PEDESTRIAN_COLUMNS if header == PEDESTRIAN_COLUMNS or path.name.startswith("pedestrian") else VEHICLE_COLUMNS
    kind = "pedestrian" if expected == PEDESTRIAN_COLUMNS else "vehicle"
    if header != expected:
        missing = [c for c in expected if c not in header]
        if missing:
            raise _bad(path, 1, missing[0], f"missing column (header must be {','.join(expected)})")
        extra = [c for c in header if c not in expected]
        what = f"unexpected column '{extra[0]}'" if extra else "columns out of order"
        raise _bad(path, 1, header[0] if not extra else extra[0], f"{what} (header must be {','.join(expected)})")
    return kind, expected


def _numeric(path: Path, df: pd.DataFrame, name: str) -> np.ndarray:
    col = df[name]
    if pd.api.types.is_bool_dtype(col.dtype):  # pandas reads a column of only true/false words as booleans
        raise _bad(path, 2, name, f"expected a number, got {str(col.iloc[0])!r}")
    if not pd.api.types.is_numeric_dtype(col.dtype):
        num = pd.to_numeric(col, errors="coerce")
        bad = np.flatnonzero(num.isna().to_numpy())
        if bad.size:
            i = int(bad[0])
            raise _bad(path, i + 2, name, f"expected a number, got {col.iloc[i]!r}")
        col = num
    values = col.to_numpy(dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        raise _bad(path, i + 2, name, "missing or NaN value" if np.isnan(values[i]) else f"non-finite value {values[i]}")
    return values


def load_tracks(path: str | os.PathLike[str], extent: Extent | None = None) -> Tracks:
    """Read and validate one INTERACTION track file (vehicle or pedestrian).

    Raises :class:`~hctrl_sumo.errors.TrackFileError` naming the file, line and column on: a missing file, a
    wrong header, a row with the wrong number of fields, a non-numeric, empty or NaN value, a non-integer
    id/frame/timestamp, a timestamp other than ``frame_id * 100``, a negative frame, a repeated frame or a gap
    inside one track, an id beyond :data:`MAX_INT`, frames spanning :data:`MAX_FRAMES` or more, bytes that are
    not UTF-8, or a value outside its physical range (:func:`~hctrl_sumo.dataset.bounds.out_of_range`, the range
    named). Headings outside (-pi, pi] but within range are normalised into it.

    :param path: the CSV file.
    :param extent: the bounding box (xmin, ymin, xmax, ymax) of the map the tracks belong to, when known:
        positions must lie within :data:`~hctrl_sumo.dataset.bounds.POSITION_MARGIN_M` of it.
    """
    p = check_input(path, TrackFileError, "track file")
    kind, columns = _kind_for(p, _read_header(p))
    # pandas makes extra fields on the first row an index that shifts every column (or, with index_col=False,
    # drops them): that row is counted here, later rows by pandas.
    with p.open("rb") as fh:
        n = [fh.readline(), fh.readline()][1].count(b",") + 1
    if n > len(columns):
        raise _bad(p, 2, f"{len(columns) + 1}", f"{n} fields, expected {len(columns)}")
    try:
        df = pd.read_csv(
            p, header=0, names=list(columns), skip_blank_lines=False, dtype={"agent_type": str},
            keep_default_na=False, na_values=list(NA_VALUES), engine="c", index_col=False,
        )
    except UnicodeDecodeError:
        raise TrackFileError(f"{p}: line {_first_undecodable_line(p)}: not UTF-8 text") from None
    except pd.errors.ParserError as exc:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
        if m:
            raise _bad(p, int(m.group(2)), f"{int(m.group(1)) + 1}", f"{m.group(3)} fields, expected {m.group(1)}") from None
        raise TrackFileError(f"{p}: not a valid CSV file ({str(exc).strip()})") from None
    except pd.errors.EmptyDataError:
        raise TrackFileError(f"{p}: line 1: empty file") from None
    if df.shape[0] == 0:
        raise TrackFileError(f"{p}: line 2: no rows after the header")

    cols: dict[str, np.ndarray] = {}
    for name in columns:
        if name == "agent_type":
            continue
        values = _numeric(p, df, name)
        if name in INT_COLUMNS:
            frac = np.flatnonzero(values != np.round(values))
            if frac.size:
                i = int(frac[0])
                raise _bad(p, i + 2, name, f"expected an integer, got {float(values[i])!r}")
            huge = np.flatnonzero(np.abs(values) > MAX_INT)
            if huge.size:
                i = int(huge[0])
                raise _bad(p, i + 2, name, f"{float(values[i])!r} is out of range (at most 2**53 in magnitude)")
            values = values.astype(np.int64)
        cols[name] = values
    agent = df["agent_type"]
    empty = np.flatnonzero(agent.isna().to_numpy())
    if empty.size:
        raise _bad(p, int(empty[0]) + 2, "agent_type", "missing value")
    agent_type = agent.to_numpy(dtype=str)

    wrong_ts = np.flatnonzero(cols["timestamp_ms"] != cols["frame_id"] * FRAME_MS)
    if wrong_ts.size:
        i = int(wrong_ts[0])
        raise _bad(p, i + 2, "timestamp_ms", f"{cols['timestamp_ms'][i]} disagrees with frame_id {cols['frame_id'][i]} (expected {cols['frame_id'][i] * FRAME_MS})")

    negative = np.flatnonzero(cols["frame_id"] < 0)
    if negative.size:
        i = int(negative[0])
        raise _bad(p, i + 2, "frame_id", f"frame {cols['frame_id'][i]} is negative (frames count from 0, "
                   f"timestamps from 0 ms)")

    span = int(cols["frame_id"].max() - cols["frame_id"].min())
    if span >= MAX_FRAMES:
        i = int(np.argmax(cols["frame_id"]))
        raise _bad(p, i + 2, "frame_id", f"frame {cols['frame_id'][i]} is {span} frames after the first frame "
                   f"{cols['frame_id'].min()} (a track file spans fewer than {MAX_FRAMES})")

    order = np.lexsort((cols["frame_id"], cols["track_id"]))
    tid, fid = cols["track_id"][order], cols["frame_id"][order]
    step = np.diff(fid)
    broken = np.flatnonzero((tid[1:] == tid[:-1]) & (step != 1))
    if broken.size:
        j = int(broken[0]) + 1
        i = int(order[j])
        problem = "repeats" if step[j - 1] == 0 else f"follows frame {fid[j - 1]} (gap)"
        raise _bad(p, i + 2, "frame_id", f"frame {fid[j]} of track {tid[j]} {problem}")

    bad = out_of_range(cols, agent_type, kind == "vehicle", extent)
    if bad:
        raise _bad(p, bad[0] + 2, bad[1], bad[2])
    sorted_cols = {name: values[order] for name, values in cols.items()}
    if kind == "vehicle":
        sorted_cols["psi_rad"] = normalise_angle(sorted_cols["psi_rad"])
    else:
        size = np.full(order.shape[0], PEDESTRIAN_LENGTH_M)
        sorted_cols.update(psi_rad=_heading_from_velocity(tid, sorted_cols["vx"], sorted_cols["vy"]), length=size, width=size)
    return Tracks(p, kind, agent_type=agent_type[order], **sorted_cols)


def _heading_from_velocity(track_id: np.ndarray, vx: np.ndarray, vy: np.ndarray, min_speed: float = 0.1) -> np.ndarray:
    """Heading (rad) from the velocity; while an agent stands still it keeps its last moving heading."""
    psi = np.arctan2(vy, vx)
    rows = np.arange(psi.shape[0])
    last_moving = np.maximum.accumulate(np.where(np.hypot(vx, vy) >= min_speed, rows, -1))
    track_start = np.maximum.accumulate(np.where(np.r_[True, track_id[1:] != track_id[:-1]], rows, 0))
    return np.where(last_moving >= track_start, psi[np.maximum(last_moving, 0)], psi)
