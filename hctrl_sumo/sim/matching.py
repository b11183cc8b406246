"""Map matching: the SUMO route (edge sequence) a recorded track drove.

:class:`LaneIndex` holds every segment of every normal lane of a network as numpy arrays, so that the nearest
lane of many points (with a heading check, so that a lane of the opposite direction never matches) is one
vectorised computation. :func:`match_route` is hidden-Markov map matching (Newson & Krumm 2009): each sampled
point of a track has as candidates the lanes near it in its direction; a Viterbi pass picks the sequence that
is close to the points and whose along-route distances agree with the distances the track travelled; the
chosen edges joined by shortest paths are the route, with the front bumper's position on its first edge
(departure) and on its last (arrival).

:func:`matched_routes` matches every track of a recording once: the result is kept on disk beside the network
(``<network folder>/routes/``), keyed by digests of the recording's rows, the network file and this module, so
that later episodes and other processes read it instead of matching again.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hctrl_sumo.dataset.tracks import Tracks
from hctrl_sumo.errors import OutputError
from hctrl_sumo.fileio import atomic_write_text
from hctrl_sumo.sim.coords import centre_to_front


@dataclass(frozen=True)
class MatchedRoute:
    """A track's route in SUMO.

    :param edges: the connected edge sequence.
    :param depart_row: row (into the track's rows) of the first matched point, where the vehicle departs.
    :param depart_lane: lane index on the first edge. :param depart_pos: front bumper position on it (m).
    :param arrival_pos: front bumper position on the last edge where the recording ends (m).
    :param arrival_row: row of the last matched point.
    """

    edges: tuple[str, ...]
    depart_row: int
    depart_lane: int
    depart_pos: float
    arrival_pos: float
    arrival_row: int


class LaneIndex:
    """All segments of a network's normal lanes (junction-internal lanes left out), for nearest-lane queries.

    :param net: a ``sumolib.net.Net``.
    :param vclass: only lanes allowing this vehicle class (default ``"passenger"``).
    :param net_file: the file ``net`` was read from (identifies the network in caches).
    """

    def __init__(self, net: Any, vclass: str = "passenger", net_file: str | os.PathLike[str] | None = None) -> None:
        self.net = net
        self.net_file = None if net_file is None else str(net_file)
        self.lanes: list[Any] = []
        a, b, lane_of, offset, scales = [], [], [], [], []
        for edge in net.getEdges():
            if edge.getFunction() == "internal":
                continue
            for lane in edge.getLanes():
                if not lane.allows(vclass):
                    continue
                shape = np.asarray(lane.getShape(), dtype=np.float64)[:, :2]
                seg = np.diff(shape, axis=0)
                lens = np.hypot(seg[:, 0], seg[:, 1])
                # SUMO positions run along the lane's length, which may differ from its drawn shape's.
                scale = lane.getLength() / max(float(lens.sum()), 1e-9)
                a.append(shape[:-1])
                b.append(shape[1:])
                offset.append(np.r_[0.0, np.cumsum(lens)[:-1]] * scale)
                lane_of.append(np.full(len(lens), len(self.lanes)))
                scales.append(np.full(len(lens), scale))
                self.lanes.append(lane)
        self._a = np.concatenate(a)
        self._d = np.concatenate(b) - self._a
        self._len2 = np.maximum(np.einsum("ij,ij->i", self._d, self._d), 1e-12)
        self._heading = np.arctan2(self._d[:, 1], self._d[:, 0])
        self._lane = np.concatenate(lane_of)
        self._offset = np.concatenate(offset)
        self._scale = np.concatenate(scales)

    @classmethod
    def from_file(cls, net_file: str | os.PathLike[str], vclass: str = "passenger") -> LaneIndex:
        """Read a ``.net.xml`` with sumolib and index it."""
        import sumolib

        return cls(sumolib.net.readNet(str(net_file)), vclass, net_file)

    def nearest(
        self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, *, max_heading_rad: float = np.pi / 4,
        lanes: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each point: the index (into :attr:`lanes`) of the nearest lane whose direction is within
        ``max_heading_rad`` of ``psi``, the distance to it (m, inf when none), and the position along it (m).

        :param lanes: restrict to these lane indices (default all).
        """
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        psi = np.atleast_1d(np.asarray(psi, dtype=np.float64))
        seg = np.arange(self._a.shape[0]) if lanes is None else np.flatnonzero(np.isin(self._lane, lanes))
        px = x[:, None] - self._a[seg, 0][None, :]
        py = y[:, None] - self._a[seg, 1][None, :]
        t = np.clip((px * self._d[seg, 0] + py * self._d[seg, 1]) / self._len2[seg], 0.0, 1.0)
        dist = np.hypot(px - t * self._d[seg, 0], py - t * self._d[seg, 1])
        dh = np.abs(np.angle(np.exp(1j * (psi[:, None] - self._heading[seg][None, :]))))
        dist = np.where(dh <= max_heading_rad, dist, np.inf)
        best = np.argmin(dist, axis=1) if seg.size else np.zeros(x.shape[0], dtype=int)
        rows = np.arange(x.shape[0])
        if not seg.size:
            return np.full(x.shape[0], -1), np.full(x.shape[0], np.inf), np.zeros(x.shape[0])
        s = seg[best]
        pos = self._offset[s] + t[rows, best] * np.sqrt(self._len2[s]) * self._scale[s]
        return self._lane[s], dist[rows, best], pos

    def per_lane(self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, *, max_heading_rad: float = np.pi / 4
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m, inf where the lane's direction differs by more than ``max_heading_rad``) and position
        along the lane (m) of every point to every lane: two arrays (points, lanes)."""
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        psi = np.atleast_1d(np.asarray(psi, dtype=np.float64))
        px = x[:, None] - self._a[None, :, 0]
        py = y[:, None] - self._a[None, :, 1]
        t = np.clip((px * self._d[:, 0] + py * self._d[:, 1]) / self._len2, 0.0, 1.0)
        dist = np.hypot(px - t * self._d[:, 0], py - t * self._d[:, 1])
        dh = np.abs(np.angle(np.exp(1j * (psi[:, None] - self._heading[None, :]))))
        dist = np.where(dh <= max_heading_rad, dist, np.inf)
        pos = self._offset + t * np.sqrt(self._len2) * self._scale
        # Segments of one lane are contiguous: reduce each block to its nearest segment.
        starts = np.flatnonzero(np.r_[True, self._lane[1:] != self._lane[:-1]])
        n_lanes = len(self.lanes)
        best_d = np.full((x.shape[0], n_lanes), np.inf)
        best_p = np.zeros((x.shape[0], n_lanes))
        bounds = np.r_[starts, self._lane.shape[0]]
        for j in range(n_lanes):
            block = dist[:, bounds[j]:bounds[j + 1]]
            k = np.argmin(block, axis=1)
            rows = np.arange(x.shape[0])
            best_d[:, j] = block[rows, k]
            best_p[:, j] = pos[:, bounds[j]:bounds[j + 1]][rows, k]
        return best_d, best_p


class _Paths:
    """Shortest-path look-ups between edges, cached: (intermediate edges, their total length)."""

    def __init__(self, net: Any, vclass: str) -> None:
        self.net, self.vclass = net, vclass
        self._cache: dict[tuple[str, str], tuple[tuple[Any, ...], float] | None] = {}

    def between(self, a: Any, b: Any) -> tuple[tuple[Any, ...], float] | None:
        key = (a.getID(), b.getID())
        if key not in self._cache:
            path, _ = self.net.getShortestPath(a, b, vClass=self.vclass)
            self._cache[key] = None if not path else (tuple(path[1:-1]), float(sum(e.getLength() for e in path[1:-1])))
        return self._cache[key]


def match_route(
    index: LaneIndex,
    x: np.ndarray,
    y: np.ndarray,
    psi: np.ndarray,
    length: float,
    *,
    every: int = 5,
    max_dist_m: float = 5.0,
    sigma_m: float = 1.0,
    beta_m: float = 3.0,
    vclass: str = "passenger",
) -> MatchedRoute | None:
    """The route a track drove (hidden-Markov map matching of its front-bumper points).

    :param x: centre x of each frame (m). :param y: centre y (m). :param psi: heading (rad, CCW from x).
    :param length: vehicle length (m), to place the front bumper.
    :param every: use every ``every``-th frame (plus the first and last) for matching (default 5 = 0.5 s).
    :param max_dist_m: lanes farther than this from a point are not its candidates (default 5 m).
    :param sigma_m: scale (m) of the point-to-lane distance cost (default 1 m).
    :param beta_m: scale (m) of the disagreement between along-route and travelled distance (default 3 m).
    :returns: ``None`` when no point of the track lies near a lane of its direction.
    """
    n = len(x)
    rows = np.unique(np.r_[np.arange(0, n, every), n - 1])
    psi_r = np.asarray(psi)[rows]
    xf, yf = centre_to_front(np.asarray(x)[rows], np.asarray(y)[rows], psi_r, length)
    dist, pos = index.per_lane(xf, yf, psi_r)
    # Candidates: per point, the nearest lane of each edge within reach.
    lanes = index.lanes
    edge_of = [ln.getEdge() for ln in lanes]
    steps: list[tuple[int, list[tuple[Any, int, float, float]]]] = []
    for i in range(rows.shape[0]):
        best: dict[str, tuple[Any, int, float, float]] = {}
        for j in np.flatnonzero(dist[i] <= max_dist_m):
            e = edge_of[j]
            if e.getID() not in best or dist[i, j] < best[e.getID()][3]:
                best[e.getID()] = (e, int(lanes[j].getIndex()), float(pos[i, j]), float(dist[i, j]))
        if best:
            steps.append((i, list(best.values())))
    if not steps:
        return None
    travelled = np.r_[0.0, np.cumsum(np.hypot(np.diff(xf), np.diff(yf)))]
    paths = _Paths(index.net, vclass)
    # Viterbi: cost[c] of the best sequence ending in candidate c of the current step, with back pointers.
    cost = np.array([(c[3] / sigma_m) ** 2 for c in steps[0][1]])
    back: list[np.ndarray] = []
    for (i0, prev), (i1, cur) in zip(steps[:-1], steps[1:]):
        moved = travelled[i1] - travelled[i0]
        trans = np.full((len(prev), len(cur)), np.inf)
        for a, (ea, _, pa, _) in enumerate(prev):
            for b, (eb, _, pb, _) in enumerate(cur):
                if ea == eb:
                    along = pb - pa
                    if along < -1.0:
                        continue  # backwards on the same edge
                else:
                    link = paths.between(ea, eb)
                    if link is None:
                        continue
                    along = ea.getLength() - pa + link[1] + pb
                    if along > 2.0 * moved + 20.0:
                        continue  # a detour the track did not drive (a lap round a ring for a lane beside it)
                trans[a, b] = abs(along - moved) / beta_m
        total = cost[:, None] + trans
        arg = np.argmin(total, axis=0)
        new = total[arg, np.arange(len(cur))] + np.array([(c[3] / sigma_m) ** 2 for c in cur])
        if not np.isfinite(new).any():
            # The track leaves the network's connectivity here: keep the best so far and restart from this step.
            arg = np.full(len(cur), -1)
            new = np.array([(c[3] / sigma_m) ** 2 for c in cur]) + float(np.min(cost))
        back.append(arg)
        cost = new
    # Walk back the best sequence; a restart (-1) cuts the route at the longest connected stretch.
    k = int(np.argmin(cost))
    chosen = [k]
    for arg in reversed(back):
        k = int(arg[k])
        if k < 0:
            break
        chosen.append(k)
    chosen.reverse()
    seq = [steps[len(steps) - len(chosen) + m][1][c] for m, c in enumerate(chosen)]
    seq_rows = [int(rows[steps[len(steps) - len(chosen) + m][0]]) for m in range(len(chosen))]
    route: list[Any] = [seq[0][0]]
    for (ea, _, _, _), (eb, _, _, _) in zip(seq[:-1], seq[1:]):
        if ea != eb:
            link = paths.between(ea, eb)
            assert link is not None
            route.extend(link[0])
            route.append(eb)
    depart_pos = seq[0][2]
    arrival_pos = seq[-1][2]
    if len(route) == 1:
        arrival_pos = max(arrival_pos, depart_pos)
    return MatchedRoute(tuple(e.getID() for e in route), seq_rows[0], seq[0][1], depart_pos, arrival_pos, seq_rows[-1])


def match_recording(index: LaneIndex, tracks: Tracks) -> dict[int, MatchedRoute | None]:
    """The matched route of every track of a recording (``None`` for a track that never lies on a lane)."""
    out: dict[int, MatchedRoute | None] = {}
    for tid in tracks.track_ids.tolist():
        s = tracks.track_rows(tid)
        out[tid] = match_route(index, tracks.x[s], tracks.y[s], tracks.psi_rad[s], float(tracks.length[s.start]))
    return out


def recording_digest(tracks: Tracks) -> str:
    """A digest of the rows that matching reads (ids, frames, poses, lengths): equal rows, equal digest, whatever
    file (or none) they came from."""
    h = hashlib.sha256()
    for column in (tracks.track_id, tracks.frame_id, tracks.x, tracks.y, tracks.psi_rad, tracks.length):
        h.update(np.ascontiguousarray(column).tobytes())
    return h.hexdigest()[:20]


@lru_cache(maxsize=16)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    h = hashlib.sha256(Path(path).read_bytes())
    h.update(Path(__file__).read_bytes())  # a change of the matching itself gives new entries
    return h.hexdigest()[:20]


def routes_cache_file(index: LaneIndex, tracks: Tracks) -> Path | None:
    """Where :func:`matched_routes` keeps a recording's routes on ``index``'s network (None: an index built from
    a network in memory, without a file)."""
    if index.net_file is None:
        return None
    net = Path(index.net_file)
    st = net.stat()
    key = f"{_file_digest(str(net.resolve()), st.st_mtime_ns, st.st_size)}-{recording_digest(tracks)}"
    return net.parent / "routes" / f"{key}.json"


def _encode(routes: dict[int, MatchedRoute | None]) -> str:
    rows = {str(tid): None if r is None else [list(r.edges), r.depart_row, r.depart_lane, r.depart_pos,
                                              r.arrival_pos, r.arrival_row] for tid, r in routes.items()}
    return json.dumps(rows)  # floats are written with repr: they read back bit for bit


def _decode(text: str) -> dict[int, MatchedRoute | None]:
    return {int(tid): None if r is None else MatchedRoute(tuple(r[0]), int(r[1]), int(r[2]), float(r[3]),
                                                          float(r[4]), int(r[5]))
            for tid, r in json.loads(text).items()}


def matched_routes(index: LaneIndex, tracks: Tracks) -> dict[int, MatchedRoute | None]:
    """:func:`match_recording`, read from the on-disk cache beside the network when an earlier run (any process)
    matched the same rows on the same network, else matched now and written there atomically. A cache folder
    that cannot be written to is not an error: the routes are then matched every time."""
    path = routes_cache_file(index, tracks)
    if path is not None and path.is_file():
        try:
            return _decode(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, TypeError, IndexError):
            pass  # unreadable or from an interrupted older writer: match again and replace it
    routes = match_recording(index, tracks)
    if path is not None:
        try:
            atomic_write_text(path, _encode(routes))
        except (OSError, OutputError):
            pass
    return routes
