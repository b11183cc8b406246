"""Stop lines of a Lanelet2 map, and which vehicles come to a stop at them, recorded people and SUMO's drivers alike.

A stop line is the ``ref_line`` of a regulatory element (:func:`~hctrl_sumo.maps.regulatory.read_elements`), or,
for an element with yield lanelets and no ``ref_line``, the end of each of its yield lanelets (the line between
the last points of its two bounds). A vehicle stops at a stop line when its front bumper comes within
:data:`STOP_LINE_REACH_M` of one at a speed under :data:`STOPPED_M_S`: people stop at a STOP sign and SUMO's
drivers at an ``allway_stop`` or a stop link; at a yield line either stops only for traffic.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

import numpy as np

from hctrl_sumo.dataset.tracks import Tracks
from hctrl_sumo.sim.coords import centre_to_front

STOP_LINE_REACH_M = 5.0
"""How near (m) a stop line a stopped vehicle's front bumper has to be to count as stopped at it."""
STOPPED_M_S = 0.5
"""Below this speed (m/s) a vehicle has come to a stop."""


def stop_lines(osm_path: str | os.PathLike[str]) -> np.ndarray:
    """The stop-line segments of a map, an array (m, 2, 2) of segment end points in the map's x/y (m).

    :raises MapError: the map cannot be read (:func:`~hctrl_sumo.maps.lanelet_map.load_map`).
    """
    from hctrl_sumo.maps.lanelet_map import load_map
    from hctrl_sumo.maps.regulatory import read_elements

    lmap = load_map(osm_path)
    lines: list[np.ndarray] = []
    for el in read_elements(lmap):
        if el.stop_lines:
            lines += [pts for _, pts in el.stop_lines]
            continue
        for lid in el.lanelets if el.kind in ("yield", "stop", "all_way_stop") else ():
            ll = lmap.lanelet_map.laneletLayer[lid]
            lines.append(np.array([[ll.leftBound[-1].x, ll.leftBound[-1].y],
                                   [ll.rightBound[-1].x, ll.rightBound[-1].y]], dtype=float))
    segments = [np.stack((pts[:-1], pts[1:]), axis=1) for pts in lines if len(pts) >= 2]
    return np.concatenate(segments) if segments else np.empty((0, 2, 2))


def near_stop_line(segments: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether each point (x, y) lies within :data:`STOP_LINE_REACH_M` of a segment of ``segments`` (m, 2, 2)."""
    p = np.stack((np.atleast_1d(x), np.atleast_1d(y)), axis=1).astype(float)
    if segments.shape[0] == 0 or p.shape[0] == 0:
        return np.zeros(p.shape[0], dtype=bool)
    a, d = segments[:, 0], segments[:, 1] - segments[:, 0]
    rel = p[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("pmk,mk->pm", rel, d) / np.maximum(np.einsum("mk,mk->m", d, d), 1e-12), 0.0, 1.0)
    gap = np.linalg.norm(rel - t[..., None] * d[None, :, :], axis=2)
    return gap.min(axis=1) <= STOP_LINE_REACH_M


def recorded_stops(tracks: Tracks, segments: np.ndarray, frames: tuple[int, int]) -> set[int]:
    """The tracks that come to a stop at a stop line within ``frames`` (inclusive)."""
    rows = (tracks.frame_id >= frames[0]) & (tracks.frame_id <= frames[1])
    rows &= np.hypot(tracks.vx, tracks.vy) < STOPPED_M_S
    xf, yf = centre_to_front(tracks.x[rows], tracks.y[rows], tracks.psi_rad[rows], tracks.length[rows])
    return {int(t) for t in np.unique(tracks.track_id[rows][near_stop_line(segments, xf, yf)])}


class StopLineWatch:
    """Which SUMO vehicles come to a stop at a stop line: call :meth:`observe` after each step.

    :param segments: the stop-line segments (:func:`stop_lines`).
    """

    def __init__(self, segments: np.ndarray) -> None:
        self.segments = segments
        self.stopped: set[str] = set()

    def observe(self, ids: Sequence[str], poses: np.ndarray) -> None:
        """Note the vehicles ``ids`` whose front-bumper pose rows (x, y, angle, speed) put them stopped at a line."""
        if not len(ids) or self.segments.shape[0] == 0:
            return
        slow = np.flatnonzero(poses[:, 3] < STOPPED_M_S)
        hit = near_stop_line(self.segments, poses[slow, 0], poses[slow, 1])
        self.stopped.update(ids[i] for i in slow[hit].tolist())


def stop_shares(groups: dict[str, list[str]], recorded: set[str], simulated: set[str]) -> dict[str, dict[str, object]]:
    """Per group of vehicle ids, the share of them that stopped at a stop line in the recording and in SUMO:
    ``{"vehicles", "recorded", "sumo"}``."""
    def share(vids: Iterable[str], stopped: set[str]) -> float | None:
        vids = list(vids)
        return round(sum(1 for v in vids if v in stopped) / len(vids), 4) if vids else None

    return {name: {"vehicles": len(v), "recorded": share(v, recorded), "sumo": share(v, simulated)}
            for name, v in groups.items()}
