"""Task routes of any Lanelet2 map, found from its routing graph and classified by heading change.

An *entry* is a lanelet where traffic enters the map: it has no predecessor in the routing graph, and no lanelet
beside it (reachable by a lane change) has one either, so a lane that opens in the middle of a road is not taken
for the map's edge. An *exit* is the same with successors. Every entry -> exit pair that the routing graph
connects without a lane change gives one :class:`TaskRoute` along the shortest such path.

A route's task comes from the net change of heading along its smoothed centreline (unwrapped, counter-clockwise
positive), ``delta``:

- ``"straight"``: ``|delta| < 45 deg``;
- ``"left"``: ``45 deg <= delta < 135 deg``; ``"right"``: ``-135 deg < delta <= -45 deg``;
- ``"uturn"``: ``|delta| >= 135 deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from hctrl_sumo.errors import MapError
from hctrl_sumo.maps.lanelet_map import LaneletMap

TASKS = ("left", "right", "straight", "uturn")
STRAIGHT_MAX_DEG = 45.0  # |heading change| below this is "straight"
UTURN_MIN_DEG = 135.0  # |heading change| from this on is "uturn"
SPACING = 0.5  # m, distance between centreline samples
SMOOTHING_SIGMA = 1.0  # m, Gaussian smoothing of the joined lanelet centrelines (removes kinks at joins)
HINT_BEHIND = 10.0  # m, how far behind ``s_hint`` :meth:`TaskRoute.project` looks
HINT_AHEAD = 20.0  # m, how far ahead of ``s_hint`` :meth:`TaskRoute.project` looks


@dataclass(frozen=True, eq=False)
class TaskRoute:
    """One entry -> exit route of a map: its lanelets, a smooth centreline with arc length, and its road edges.

    :param task: ``"left"``, ``"right"``, ``"straight"`` or ``"uturn"``.
    :param lanelet_ids: the route's lanelets in driving order, each a routing-graph successor of the one before.
    :param centerline: (N, 2) projected x, y in metres, resampled every ``SPACING`` (0.5 m) of arc length (the
        last step may be shorter), smooth across lanelet joins; from the entry's start to the exit's end.
    :param s: (N,) arc length of each centreline point from the route's start along the polyline, metres.
    :param left_bound: (L, 2) the left road edge along the route (the lanelets' left boundaries joined).
    :param right_bound: (R, 2) the right road edge along the route.
    """

    task: str
    lanelet_ids: tuple[int, ...]
    centerline: np.ndarray
    s: np.ndarray
    left_bound: np.ndarray
    right_bound: np.ndarray
    heading: np.ndarray = field(init=False, repr=False)
    _seg_start: np.ndarray = field(init=False, repr=False)
    _seg_dir: np.ndarray = field(init=False, repr=False)
    _seg_len: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.centerline) < 2 or len(self.s) != len(self.centerline):
            raise ValueError("a route needs at least two centreline points and one arc length per point")
        diff = np.diff(self.centerline, axis=0)
        seg_len = np.hypot(diff[:, 0], diff[:, 1])
        object.__setattr__(self, "heading", _headings(self.centerline, self.s))
        object.__setattr__(self, "_seg_start", self.centerline[:-1])
        object.__setattr__(self, "_seg_dir", diff / seg_len[:, None])
        object.__setattr__(self, "_seg_len", seg_len)

    @property
    def length(self) -> float:
        """Length of the centreline, metres."""
        return float(self.s[-1])

    @property
    def entry_id(self) -> int:
        """The entry lanelet's id."""
        return self.lanelet_ids[0]

    @property
    def exit_id(self) -> int:
        """The exit lanelet's id."""
        return self.lanelet_ids[-1]

    def project(self, xy: np.ndarray, s_hint: float | None = None) -> tuple[float, float]:
        """Arc length and signed lateral offset of a point relative to the centreline.

        The nearest point of the centreline polyline is used; before the start and past the end the first and
        last segments are extended, so ``s`` can be negative or exceed :attr:`length` there.

        :param xy: (2,) projected x, y in metres.
        :param s_hint: optional arc length (m) near the answer, e.g. the previous step's; the search is then kept
            to ``[s_hint - HINT_BEHIND, s_hint + HINT_AHEAD]``, which keeps a route that passes near itself
            (a U-turn) from jumping to its other part. Default: search the whole route.
        :returns: ``(s, d)``: arc length from the route's start (m), and lateral offset (m, positive to the left).
        """
        point = np.asarray(xy, dtype=float)
        has_hint = s_hint is not None
        s_out, lateral = _project(float(point[0]), float(point[1]), self._seg_start, self._seg_dir, self._seg_len,
                                  self.s, has_hint, float(s_hint) if has_hint else 0.0)
        return s_out, lateral

    def point_at(self, s: float) -> np.ndarray:
        """The centreline pose at arc length ``s`` (clamped to ``[0, length]``).

        :param s: arc length from the route's start, metres.
        :returns: (3,) x, y in metres and heading in radians (x axis = 0, counter-clockwise, in (-pi, pi]).
        """
        s = min(max(float(s), 0.0), self.length)
        x = np.interp(s, self.s, self.centerline[:, 0])
        y = np.interp(s, self.s, self.centerline[:, 1])
        heading = np.interp(s, self.s, self.heading)
        return np.array([x, y, np.pi - (np.pi - heading) % (2.0 * np.pi)])

    @property
    def heading_change(self) -> float:
        """Net heading change from the route's start to its end, radians (counter-clockwise positive)."""
        return float(self.heading[-1] - self.heading[0])


@numba.njit(cache=True)
def _project(px: float, py: float, seg_start: np.ndarray, seg_dir: np.ndarray, seg_len: np.ndarray, s: np.ndarray,
             has_hint: bool, s_hint: float) -> tuple[float, float]:
    """:meth:`TaskRoute.project` of the point (px, py), compiled: over the segments in the hint's window (all of
    them without one), the projection clamped to each segment (the first and last extended), the nearest one."""
    n = seg_len.shape[0]
    lo, hi = 0, n
    if has_hint:
        lo = min(max(0, int(np.searchsorted(s, s_hint - HINT_BEHIND, side="right")) - 1), hi - 1)
        hi = max(lo + 1, min(hi, int(np.searchsorted(s, s_hint + HINT_AHEAD, side="left"))))
    best = np.inf
    bi = lo
    b_along = 0.0
    b_off0 = 0.0
    b_off1 = 0.0
    for i in range(lo, hi):
        r0 = px - seg_start[i, 0]
        r1 = py - seg_start[i, 1]
        d0 = seg_dir[i, 0]
        d1 = seg_dir[i, 1]
        along = r0 * d0 + r1 * d1
        lower = -np.inf if i == 0 else 0.0
        upper = np.inf if i == n - 1 else seg_len[i]
        along = min(max(along, lower), upper)
        o0 = r0 - along * d0
        o1 = r1 - along * d1
        dist2 = o0 * o0 + o1 * o1
        if dist2 < best or i == lo:
            best = dist2
            bi = i
            b_along = along
            b_off0 = o0
            b_off1 = o1
    cross = seg_dir[bi, 0] * b_off1 - seg_dir[bi, 1] * b_off0
    lateral = math.copysign(math.sqrt(best), cross) if best > 0.0 else 0.0
    return s[bi] + b_along, lateral


def _headings(centerline: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unwrapped heading (radians) of a polyline at each of its points, from central differences."""
    grad = np.gradient(centerline, s, axis=0)
    return np.unwrap(np.arctan2(grad[:, 1], grad[:, 0]))


def start_pose(route: TaskRoute) -> np.ndarray:
    """Where the ego starts a route: the entry's first centreline point at the map's edge, heading along it.

    :param route: the task route.
    :returns: (3,) x, y in metres and heading in radians.
    """
    return route.point_at(0.0)


def classify(heading_change: float) -> str:
    """The task of a route from its net heading change (radians, counter-clockwise positive); see the module doc."""
    deg = np.degrees(heading_change)
    if abs(deg) < STRAIGHT_MAX_DEG:
        return "straight"
    if abs(deg) >= UTURN_MIN_DEG:
        return "uturn"
    return "left" if deg > 0 else "right"


def _beside(lmap: LaneletMap, ll) -> list:
    graph = lmap.routing_graph
    return [*graph.lefts(ll), *graph.rights(ll)]


def entry_lanelets(lmap: LaneletMap) -> list[int]:
    """Ids (ascending) of the lanelets where traffic enters the map (see the module doc)."""
    graph = lmap.routing_graph
    return sorted(
        ll.id
        for ll in lmap.lanelet_map.laneletLayer
        if not graph.previous(ll) and not any(graph.previous(b) for b in _beside(lmap, ll))
    )


def exit_lanelets(lmap: LaneletMap) -> list[int]:
    """Ids (ascending) of the lanelets where traffic leaves the map (see the module doc)."""
    graph = lmap.routing_graph
    return sorted(
        ll.id
        for ll in lmap.lanelet_map.laneletLayer
        if not graph.following(ll) and not any(graph.following(b) for b in _beside(lmap, ll))
    )


def _xy(linestring) -> np.ndarray:
    return np.array([(p.x, p.y) for p in linestring], dtype=float)


def _join(parts: list[np.ndarray]) -> np.ndarray:
    """Concatenate polylines, dropping points that repeat the previous one (lanelet joins share points)."""
    xy = np.vstack(parts)
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
    return xy[keep]


def _resample(xy: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` metres of arc length along ``xy`` (plus its last point), and their arc lengths."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    s = np.arange(int(np.floor(arc[-1] / spacing + 1e-9)) + 1) * spacing
    if arc[-1] - s[-1] > 1e-6:
        s = np.append(s, arc[-1])
    return np.column_stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])]), s


def _smooth(xy: np.ndarray, sigma_points: float) -> np.ndarray:
    """Gaussian smoothing that keeps both end points: the ends are padded by point reflection."""
    k = min(int(np.ceil(3.0 * sigma_points)), len(xy) - 1)
    if k < 1:
        return xy
    offsets = np.arange(-k, k + 1)
    weights = np.exp(-0.5 * (offsets / sigma_points) ** 2)
    weights /= weights.sum()
    head = 2.0 * xy[0] - xy[k:0:-1]
    tail = 2.0 * xy[-1] - xy[-2 : -k - 2 : -1]
    padded = np.vstack([head, xy, tail])
    return np.column_stack([np.convolve(padded[:, i], weights, mode="valid") for i in range(2)])


def build_route(lmap: LaneletMap, lanelet_ids: list[int] | tuple[int, ...]) -> TaskRoute:
    """A :class:`TaskRoute` along the given consecutive lanelets, its task classified by heading change.

    :param lmap: the loaded map.
    :param lanelet_ids: lanelets in driving order.
    """
    layer = lmap.lanelet_map.laneletLayer
    lanelets = [layer[i] for i in lanelet_ids]
    raw = _join([_xy(ll.centerline)[:, :2] for ll in lanelets])
    dense, _ = _resample(raw, SPACING)
    centerline, _ = _resample(_smooth(dense, SMOOTHING_SIGMA / SPACING), SPACING)
    # Arc length of the final polyline itself, so that project() and point_at() are exact inverses.
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(centerline, axis=0).T))])
    heading = _headings(centerline, s)
    return TaskRoute(
        task=classify(float(heading[-1] - heading[0])),
        lanelet_ids=tuple(int(i) for i in lanelet_ids),
        centerline=centerline,
        s=s,
        left_bound=_join([_xy(ll.leftBound) for ll in lanelets]),
        right_bound=_join([_xy(ll.rightBound) for ll in lanelets]),
    )


def task_routes(lmap: LaneletMap) -> list[TaskRoute]:
    """Every entry -> exit route of the map, ordered by (entry id, exit id).

    :param lmap: the loaded map.
    :raises MapError: no exit can be reached from any entry without a lane change.
    """
    graph = lmap.routing_graph
    layer = lmap.lanelet_map.laneletLayer
    exits = exit_lanelets(lmap)
    routes = []
    for entry in entry_lanelets(lmap):
        for exit_ in exits:
            path = graph.shortestPath(layer[entry], layer[exit_], 0, False)
            if path is not None:
                routes.append(build_route(lmap, [ll.id for ll in path]))
    if not routes:
        raise MapError(f"{lmap.path}: no exit of the map can be reached from any entry")
    return routes


def routes_by_task(lmap: LaneletMap) -> dict[str, list[TaskRoute]]:
    """:func:`task_routes` grouped by task; every task of ``TASKS`` is a key (its list may be empty)."""
    grouped: dict[str, list[TaskRoute]] = {task: [] for task in TASKS}
    for route in task_routes(lmap):
        grouped[route.task].append(route)
    return grouped
