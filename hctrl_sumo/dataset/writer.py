"""Writing INTERACTION track files: :func:`write_tracks` writes a :class:`~hctrl_sumo.dataset.tracks.Tracks`
atomically, refusing what :func:`~hctrl_sumo.dataset.tracks.load_tracks` would not read back;
:class:`TrackRecorder` collects the states of a running simulation frame by frame and writes them as a recording.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hctrl_sumo.dataset.bounds import out_of_range
from hctrl_sumo.dataset.tracks import (
    FLOAT_COLUMNS,
    FRAME_MS,
    NA_VALUES,
    PEDESTRIAN_COLUMNS,
    VEHICLE_COLUMNS,
    Tracks,
)
from hctrl_sumo.errors import TrackFileError
from hctrl_sumo.fileio import atomic_open


def _rounded(values: np.ndarray, decimals: int | None) -> np.ndarray:
    return values if decimals is None else np.round(values, decimals) + 0.0  # + 0.0 turns -0.0 into 0.0


def _format_column(values: np.ndarray, decimals: int | None) -> list[str]:
    if decimals is None:
        return [repr(v) for v in values.tolist()]
    if decimals == 0:
        return [f"{v:.0f}" for v in values.tolist()]
    return [f"{v:.{decimals}f}".rstrip("0").rstrip(".") for v in values.tolist()]


def _unwritable(tracks: Tracks, floats: dict[str, np.ndarray], decimals: int | None) -> str | None:
    """What in ``tracks`` :func:`load_tracks` would refuse, or ``None``.

    :param floats: the float columns to write, as read back: rounded to ``decimals`` once they are in range.
    """
    if len(tracks) == 0:
        return "an empty recording"

    def where(i: int) -> str:
        return f"track {tracks.track_id[i]} at frame {tracks.frame_id[i]}"

    for name, values in floats.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            return f"{where(bad[0])}: {name} is {values[bad[0]]}"
    if np.any(tracks.frame_id < 0):
        return f"{where(int(np.argmin(tracks.frame_id)))}: a negative frame"
    sized = tracks.kind == "vehicle"
    out = out_of_range(floats, tracks.agent_type, sized)
    if out:
        return f"{where(out[0])}: {out[2]}"
    floats.update({name: _rounded(values, decimals) for name, values in floats.items()})
    out = out_of_range(floats, tracks.agent_type, sized)
    if out:
        return f"{where(out[0])}: {out[2]}, once rounded to {decimals} decimals"
    for i, agent in enumerate(tracks.agent_type.tolist()):
        unencodable = agent.encode("utf-8", "replace").decode("utf-8") != agent  # lone surrogates
        if agent in NA_VALUES or any(c in agent for c in ',"\r\n\x00') or unencodable:
            return f"{where(i)}: agent_type {agent!r}"
    order = np.lexsort((tracks.frame_id, tracks.track_id))
    tid, fid = tracks.track_id[order], tracks.frame_id[order]
    broken = np.flatnonzero((tid[1:] == tid[:-1]) & (np.diff(fid) != 1))
    if broken.size:
        return f"{where(order[broken[0] + 1])}: its frames repeat or skip one"
    return None


def write_tracks(path: str | os.PathLike[str], tracks: Tracks, decimals: int | None = None) -> None:
    """Write ``tracks`` as an INTERACTION track file, atomically, rows ordered by (track_id, frame_id).

    :param path: the target CSV; pedestrian tracks are written with the eight pedestrian columns.
    :param decimals: round floats to this many decimals (3 = mm, used by recordings to stay small); ``None``
        (default) writes them exactly (shortest round-trip representation).
    :raises TrackFileError: nothing to write, a non-finite value or one outside its physical range, before or
        after rounding (map extent aside, :func:`~hctrl_sumo.dataset.bounds.out_of_range`), a negative frame, an
        agent type that is empty, NA-like or holds a comma, quote, line break or NUL, or a track whose frames
        repeat or skip one (nothing is written).
    """
    columns = PEDESTRIAN_COLUMNS if tracks.kind == "pedestrian" else VEHICLE_COLUMNS
    floats = {name: getattr(tracks, name) for name in columns if name in FLOAT_COLUMNS}
    problem = _unwritable(tracks, floats, decimals)
    if problem:
        raise TrackFileError(f"{path}: cannot write {problem} (the file would not read back)")
    text_cols: list[list[str]] = []
    for name in columns:
        if name in floats:
            text_cols.append(_format_column(floats[name], decimals))
        else:
            text_cols.append([str(v) for v in getattr(tracks, name).tolist()])
    lines = [",".join(row) for row in zip(*text_cols)]
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        if lines:
            fh.write("\n".join(lines) + "\n")


def tracks_from_rows(
    path: str | os.PathLike[str],
    track_id: np.ndarray,
    frame_id: np.ndarray,
    agent_type: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    psi_rad: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    kind: str = "vehicle",
) -> Tracks:
    """Build a :class:`Tracks` from unsorted row arrays (timestamps follow from the frames).

    :param path: where the recording will be written (used in messages).
    :param kind: ``"vehicle"`` (default) or ``"pedestrian"``.
    """
    tid = np.asarray(track_id, dtype=np.int64)
    fid = np.asarray(frame_id, dtype=np.int64)
    order = np.lexsort((fid, tid))

    def f(a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=np.float64)[order]

    return Tracks(
        Path(path), kind, tid[order], fid[order], fid[order] * FRAME_MS, np.asarray(agent_type, dtype=str)[order],
        f(x), f(y), f(vx), f(vy), f(psi_rad), f(length), f(width),
    )


class TrackRecorder:
    """Collects agent states frame by frame and writes them as an INTERACTION vehicle track file.

    Call :meth:`add` once per agent and frame (in any order), then :meth:`write`. A track that disappears and
    reappears would break the file's one-run-per-track rule, so :meth:`add` refuses it.
    """

    def __init__(self) -> None:
        self._rows: list[tuple[int, int, str, float, float, float, float, float, float, float]] = []
        self._last_frame: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def add(
        self, track_id: int, frame_id: int, x: float, y: float, vx: float, vy: float, psi_rad: float,
        length: float, width: float, agent_type: str = "car",
    ) -> None:
        """Record one agent at one frame.

        :param x: centre x (m). :param y: centre y (m). :param vx: velocity x (m/s). :param vy: velocity y (m/s).
        :param psi_rad: heading (rad, counter-clockwise from x). :param length: m. :param width: m.
        """
        last = self._last_frame.get(track_id)
        if last is not None and frame_id != last + 1:
            raise ValueError(f"track {track_id}: frame {frame_id} does not follow frame {last}")
        self._last_frame[track_id] = frame_id
        self._rows.append((track_id, frame_id, agent_type, x, y, vx, vy, psi_rad, length, width))

    def tracks(self, path: str | os.PathLike[str] = "recording.csv") -> Tracks:
        """The recorded rows as a :class:`Tracks`."""
        if not self._rows:
            raise ValueError("nothing recorded")
        tid, fid, agent, x, y, vx, vy, psi, length, width = zip(*self._rows)
        return tracks_from_rows(path, np.array(tid), np.array(fid), np.array(agent), np.array(x), np.array(y),
                                np.array(vx), np.array(vy), np.array(psi), np.array(length), np.array(width))

    def write(self, path: str | os.PathLike[str], decimals: int | None = 3) -> Tracks:
        """Write the recording atomically (floats rounded to ``decimals``, default 3 = mm) and return it."""
        tracks = self.tracks(path)
        write_tracks(path, tracks, decimals=decimals)
        return tracks
