"""Reactive agents: the recorded demand driven by SUMO's default car-following and junction models.

Each recorded vehicle is inserted at its recorded first pose, time and speed (front bumper on the matched lane),
on the route matched from its track (:func:`~hctrl_sumo.sim.matching.match_route`), arriving where its
recording ends; from there SUMO drives it, with the desired speed, speed factor, acceleration and deceleration
calibrated on its own track (:func:`~hctrl_sumo.sim.drivers.calibrate_drivers`). Vehicles already under way at
the start frame are inserted at their pose of that frame on the rest of their route. A vehicle that left the
recorded area in a queue (whose head is beyond the map) is held where it left until the time it left
(:data:`QUEUED_EXIT_M_S`): the recording's downstream boundary, which queues the vehicles behind it as they were
recorded queueing. The protocol is the replay's::

    traffic = ReactiveTraffic(sim, tracks, net_file, start_frame=a)
    for frame in range(a, b + 1):
        traffic.apply(frame)
        sim.step()
        traffic.observe()
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hctrl_sumo.dataset.tracks import FRAME_S, Tracks
from hctrl_sumo.sim.coords import centre_to_front
from hctrl_sumo.sim.drivers import Driver, calibrate_drivers
from hctrl_sumo.sim.matching import LaneIndex, MatchedRoute, matched_routes
from hctrl_sumo.sim.network import NetworkFiles
from hctrl_sumo.sim.replay import VEHICLE_PREFIX, simulator_fault, vehicle_id
from hctrl_sumo.sim.session import SumoSession, sumo_errors

_DEFAULT_DECEL = 4.5
"""SUMO's default comfortable deceleration of a passenger car (m/s^2), for a vehicle with no calibrated driver."""

STANDING_M_S = 1.0
QUEUED_S = 1.0
"""A vehicle recorded under :data:`STANDING_M_S` for this long or longer (s) on its trip queued or yielded: its
travel time is the junction's and the traffic's as much as its driver's, so ``free_travel_time_ratio`` leaves it out."""

QUEUED_EXIT_M_S = 3.0
"""A track that leaves the recorded area (its recording ends before the recording does) slower than this (m/s)
left it in a queue whose head is outside the map: the time it left at is the recording's downstream boundary,
which SUMO's network does not hold. It is kept: the vehicle leaves no earlier than it was recorded leaving
(:attr:`Departure.exit_s`), and the vehicles behind it queue as the recorded ones did. Exits are driven at
6-12 m/s where nothing holds them (curve speeds of the SR roundabout and of the bundled maps)."""
HOLD_AHEAD_M = 1.0
"""A trip of one edge is held only where it leaves the recording this far (m) or more ahead of its departure:
SUMO stops a vehicle only ahead of where it is."""

INSERT_DECEL_SHARE = 0.9
"""A departure moved back before a link its vehicle yields at leaves it room to stop at this share of its
``decel`` (SUMO's insertion check brakes at ``decel`` itself; the margin keeps rounding from refusing it)."""

MIN_RATIO_TRIP_S = 2.0
"""Recorded trips shorter than this (s; a vehicle that leaves soon after the start) are left out of the
travel-time ratios, where one step of 0.1 s would move the ratio by 5 % or more."""


@dataclass(frozen=True)
class Departure:
    """When and where a recorded vehicle enters SUMO in reactive mode.

    :param frame: the frame it departs at. :param edges: its route from the departure edge on.
    :param lane: departure lane index. :param pos: front-bumper position on the first edge (m).
    :param speed: departure speed (m/s). :param arrival_pos: front-bumper position on the last edge (m).
    :param travel_time_s: its recorded time from departure to the end of its recording (s).
    :param driver: its calibrated driver (``None``: SUMO's default passenger car).
    :param stood_s: how long it was recorded under :data:`STANDING_M_S` on that trip (s).
    :param exit_s: the time (s) it left the recorded area in a queue (:data:`QUEUED_EXIT_M_S`), before which
        SUMO holds it at the end of its trip (``None``: it left freely, or the recording ended first).
    :param exit_lane: the lane index on its last edge where it left. :param exit_pos: where on that lane SUMO
        holds it (m): its arrival position, inside the lane's length as the network gives it.
    """

    track_id: int
    frame: int
    edges: tuple[str, ...]
    lane: int
    pos: float
    speed: float
    arrival_pos: float
    travel_time_s: float
    length: float
    width: float
    driver: Driver | None = None
    stood_s: float = 0.0
    exit_s: float | None = None
    exit_lane: int = 0
    exit_pos: float = 0.0


def match_tracks(index: LaneIndex, tracks: Tracks) -> dict[int, MatchedRoute | None]:
    """The matched route of every track of a recording (``None`` for a track that never lies on a lane), read
    from the on-disk cache beside the network when it was matched before
    (:func:`~hctrl_sumo.sim.matching.matched_routes`)."""
    return matched_routes(index, tracks)


def plan_departure(tracks: Tracks, index: LaneIndex, tid: int, route: MatchedRoute, start_frame: int,
                   driver: Driver | None = None) -> Departure | None:
    """Where and when track ``tid`` enters SUMO when the simulation starts at ``start_frame`` (``None``: its
    recording ends before the start, or it cannot be placed on its route); ``driver`` is its calibrated driver."""
    t = tracks
    s = t.track_rows(tid)
    f0 = int(t.frame_id[s.start])
    first, last = f0 + route.depart_row, f0 + route.arrival_row
    if last < start_frame:
        return None
    edges, lane, pos = route.edges, route.depart_lane, route.depart_pos
    if first < start_frame:
        # Under way at the start: depart from its pose at the start frame on the rest of its route.
        r = s.start + start_frame - f0
        on_route = set(edges)
        lanes = np.array([i for i, ln in enumerate(index.lanes) if ln.getEdge().getID() in on_route])
        xf, yf = centre_to_front(t.x[r], t.y[r], t.psi_rad[r], t.length[r])
        li, dist, p = index.nearest(np.atleast_1d(xf), np.atleast_1d(yf), np.atleast_1d(t.psi_rad[r]),
                                    lanes=lanes, max_heading_rad=np.pi / 2)
        if not np.isfinite(dist[0]):
            return None
        lane_obj = index.lanes[int(li[0])]
        k = edges.index(lane_obj.getEdge().getID())
        edges, lane, pos, first = edges[k:], int(lane_obj.getIndex()), float(p[0]), start_frame
    r0 = s.start + first - f0
    first_edge = index.net.getEdge(edges[0])
    pos = min(pos, first_edge.getLength())
    decel, factor = (_DEFAULT_DECEL, 0.8) if driver is None else (driver.decel, driver.speed_factor)
    top = first_edge.getLanes()[lane].getSpeed()
    # SUMO refuses a departure faster than the vehicle's own top speed on its lane (speed factor times the lane's).
    top = top if driver is None else min(factor * top, driver.max_speed)
    recorded = min(float(np.hypot(t.vx[r0], t.vy[r0])), 0.95 * top)
    lead = 0
    if first > start_frame and recorded > 0.0:
        # SUMO inserts a vehicle only where it can still stop before a link it yields at: one recorded past that
        # point (a track that begins at the stop line or inside the junction) departs as far back as it needs to
        # stop from its recorded speed, as much earlier as it takes to drive that far.
        yield_m = _insertion_speed(_full_net(index), edges, lane, pos, decel, factor)[1]
        back = min(recorded ** 2 / (2.0 * INSERT_DECEL_SHARE * decel) - yield_m, pos)
        if back > 0.0:
            lead = min(int(np.ceil(back / (recorded * FRAME_S))), first - start_frame)
            pos -= min(back, lead * recorded * FRAME_S)
    cap, yield_m = _insertion_speed(_full_net(index), edges, lane, pos, decel, factor)
    braking = min(cap, float(np.sqrt(2.0 * decel * max(yield_m, 0.0))))
    speed = min(recorded, 0.95 * float(braking))
    arrival = route.arrival_pos if len(edges) > 1 else max(route.arrival_pos, pos)
    trip = slice(r0, s.start + last - f0 + 1)
    stood = float((np.hypot(t.vx[trip], t.vy[trip]) < STANDING_M_S).sum() * FRAME_S)
    end = s.start + last - f0
    exit_s, exit_lane, exit_pos = None, 0, 0.0
    # Left the recorded area in a queue (the recording goes on after it): held to the time it left, on the lane it
    # left by, no farther than that lane's end (the lanes of an edge differ in length; SUMO refuses a stop past it).
    if int(t.frame_id[s.stop - 1]) < t.last_frame and np.hypot(t.vx[end], t.vy[end]) < QUEUED_EXIT_M_S and last > first:
        exit_lane = _lane_at(t, index, end, edges[-1])
        length = index.net.getEdge(edges[-1]).getLanes()[exit_lane].getLength()
        exit_pos = min(arrival, math.floor(length * 1000.0) / 1000.0)
        if len(edges) > 1 or exit_pos >= pos + HOLD_AHEAD_M:
            exit_s = last * FRAME_S
    return Departure(int(tid), first - lead, tuple(edges), lane, pos, speed, arrival, (last - first + lead) * FRAME_S,
                     float(t.length[r0]), float(t.width[r0]), driver, stood, exit_s, exit_lane, exit_pos)


def _lane_at(t: Tracks, index: LaneIndex, row: int, edge: str) -> int:
    """The index of the lane of ``edge`` nearest to the front bumper of row ``row`` of ``t``."""
    lanes = np.array([i for i, ln in enumerate(index.lanes) if ln.getEdge().getID() == edge])
    xf, yf = centre_to_front(t.x[row], t.y[row], t.psi_rad[row], t.length[row])
    li, _, _ = index.nearest(np.atleast_1d(xf), np.atleast_1d(yf), np.atleast_1d(t.psi_rad[row]), lanes=lanes,
                             max_heading_rad=np.pi / 2)
    return int(index.lanes[int(li[0])].getIndex())


def _insertion_speed(net: Any, edges: tuple[str, ...] | list[str], lane: int, pos: float, decel: float,
                     factor: float, horizon_m: float = 150.0) -> tuple[float, float]:
    """How fast SUMO inserts a vehicle at ``pos`` on lane ``lane`` of ``edges[0]``: the highest speed from which
    it can brake, within ``decel``, to each lane's speed ahead on its route (times its speed ``factor``) by that
    lane's start, and the distance (m) to the first link it has to yield at (one that is not major; inf where
    none is within ``horizon_m``), before which it must be able to stop."""
    cur = net.getEdge(edges[0]).getLanes()[lane]
    dist = cur.getLength() - pos - 0.5
    cap = np.inf
    for nxt in edges[1:]:
        if dist > horizon_m:
            break
        links = [c for c in cur.getOutgoing() if c.getTo().getID() == nxt]
        links = links or [c for ln in cur.getEdge().getLanes() for c in ln.getOutgoing() if c.getTo().getID() == nxt]
        if not links:
            break
        link = links[0]
        if link.getState() != "M":
            return cap, dist
        via = link.getViaLaneID()
        # a network read without its internal lanes has no via lane: the junction's length is left out
        vias = [net.getLane(via)] if via and net.hasEdge(via.rsplit("_", 1)[0]) else []
        for ahead in vias + [link.getToLane()]:
            cap = min(cap, float(np.sqrt((factor * ahead.getSpeed()) ** 2 + 2.0 * decel * max(dist, 0.0))))
            dist += ahead.getLength()
        cur = link.getToLane()
    return cap, np.inf


def plan_departures(tracks: Tracks, index: LaneIndex, routes: dict[int, MatchedRoute | None],
                    start_frame: int, drivers: dict[int, Driver] | None = None) -> dict[int, list[Departure]]:
    """Departures by frame of every matched track still recorded at ``start_frame`` or later, each with its
    driver from ``drivers`` (default none: SUMO's default car)."""
    out: dict[int, list[Departure]] = {}
    for tid, route in routes.items():
        driver = None if drivers is None else drivers.get(tid)
        dep = None if route is None else plan_departure(tracks, index, tid, route, start_frame, driver)
        if dep is not None:
            out.setdefault(dep.frame, []).append(dep)
    return out


_INDEX_CACHE: dict[tuple[str, float], LaneIndex] = {}
_ROUTE_CACHE: dict[tuple[str, str, int, int, int], dict[int, MatchedRoute | None]] = {}
_DRIVER_CACHE: dict[tuple[str, str, int, int, int], dict[int, Driver]] = {}
_FULL_NET_CACHE: dict[str, Any] = {}


def lane_index_for(net: LaneIndex | NetworkFiles | str | os.PathLike[str]) -> LaneIndex:
    """The :class:`LaneIndex` of a network (file path or :class:`NetworkFiles`), built once per process."""
    if isinstance(net, LaneIndex):
        return net
    path = Path(net.net if isinstance(net, NetworkFiles) else net)
    key = (str(path.resolve()), path.stat().st_mtime)
    if key not in _INDEX_CACHE:
        _INDEX_CACHE[key] = LaneIndex.from_file(path)
    return _INDEX_CACHE[key]


def routes_for(index: LaneIndex, tracks: Tracks) -> dict[int, MatchedRoute | None]:
    """:func:`match_tracks`, remembered per network and recording for the rest of the process."""
    key = (str(index.net_file), str(tracks.path), len(tracks), tracks.first_frame, tracks.last_frame)
    if key not in _ROUTE_CACHE:
        _ROUTE_CACHE[key] = match_tracks(index, tracks)
    return _ROUTE_CACHE[key]


def _full_net(index: LaneIndex) -> Any:
    """The network of ``index`` read with its junctions' internal lanes (once per process); an index built from a
    network in memory has only its own."""
    import sumolib

    if index.net_file is None:
        return index.net
    if index.net_file not in _FULL_NET_CACHE:
        _FULL_NET_CACHE[index.net_file] = sumolib.net.readNet(index.net_file, withInternal=True)
    return _FULL_NET_CACHE[index.net_file]


def drivers_for(index: LaneIndex, tracks: Tracks) -> dict[int, Driver]:
    """:func:`~hctrl_sumo.sim.drivers.calibrate_drivers` on the network of ``index``, remembered per network and
    recording for the rest of the process."""
    key = (str(index.net_file), str(tracks.path), len(tracks), tracks.first_frame, tracks.last_frame)
    if key not in _DRIVER_CACHE:
        _DRIVER_CACHE[key] = calibrate_drivers(tracks, _full_net(index))
    return _DRIVER_CACHE[key]


class ReactiveTraffic:
    """Inserts the recorded demand into SUMO and leaves the driving to SUMO.

    :param session: a started session on the recording's network.
    :param tracks: the recording.
    :param network: the network: a :class:`LaneIndex`, :class:`NetworkFiles` or ``.net.xml`` path.
    :param start_frame: the first frame to be simulated (vehicles under way then are inserted at their pose
        of that frame); default the recording's first frame.
    :param routes: matched routes per track (default :func:`routes_for`, matched once per process).
    :param drivers: calibrated drivers per track (default :func:`drivers_for`, calibrated once per process).
    :param prefix: prefix of the SUMO vehicle ids. :param exclude: track ids never to insert.
    """

    def __init__(self, session: SumoSession, tracks: Tracks, network: LaneIndex | NetworkFiles | str | os.PathLike[str],
                 *, start_frame: int | None = None, routes: dict[int, MatchedRoute | None] | None = None,
                 drivers: dict[int, Driver] | None = None, prefix: str = VEHICLE_PREFIX,
                 exclude: Iterable[int] = ()) -> None:
        self.session = session
        self.tracks = tracks
        self.index = lane_index_for(network)
        self.prefix = prefix
        self.excluded = {int(t) for t in exclude}
        self.start_frame = tracks.first_frame if start_frame is None else int(start_frame)
        self.routes = routes if routes is not None else routes_for(self.index, tracks)
        self.unmatched = sorted(t for t, r in self.routes.items() if r is None)
        self.drivers = drivers if drivers is not None else drivers_for(self.index, tracks)
        self.departures = plan_departures(tracks, self.index, self.routes, self.start_frame, self.drivers)
        self.inserted: dict[str, Departure] = {}
        self.departed_at: dict[str, float] = {}
        self.arrived_at: dict[str, float] = {}
        self._held: dict[int, list[str]] = {}

    def apply(self, frame: int) -> None:
        """Add the vehicles departing at ``frame`` (call before the step that shows it).

        :raises SimulatorFault: SUMO refused one of them (the vehicle, the recording, the frame, SUMO's message).
        """
        for dep in self.departures.get(int(frame), []):
            if dep.track_id in self.excluded:
                continue
            vid = vehicle_id(dep.track_id, self.prefix)
            try:
                self._insert(vid, dep)
            except sumo_errors() as exc:
                raise simulator_fault(self.tracks, frame, exc, vid) from None
        self.release_holds(frame)

    def _insert(self, vid: str, dep: Departure) -> None:
        rid = f"{vid}_route"
        self.session.add_route(rid, dep.edges)
        self.session.add_vehicle(vid, rid, depart_lane=dep.lane, depart_pos=round(dep.pos, 3),
                                 depart_speed=round(dep.speed, 3), arrival_pos=round(dep.arrival_pos, 3),
                                 length=dep.length, width=dep.width,
                                 driver=None if dep.driver is None else dep.driver.params())
        self.inserted[vid] = dep
        if dep.exit_s is not None:
            # A stop where it left the recording, until the time it left.
            self.session.api.vehicle.setStop(vid, dep.edges[-1], dep.exit_pos, dep.exit_lane, duration=0.0,
                                             until=dep.exit_s)
            self._held.setdefault(int(round(dep.exit_s / FRAME_S)), []).append(vid)

    def release_holds(self, frame: int) -> None:
        """Lift the exit stop of each held vehicle whose recorded exit is ``frame`` and that has not reached it yet
        (or is still waiting to be inserted): it is as late as the recording already, and a SUMO stop would halt
        it (:meth:`apply` calls this; call it alone for the frames after the last one whose departures are added)."""
        v = self.session.api.vehicle
        held = self._held.pop(int(frame), [])
        # one taken out of the simulation (by the environment round an ego, say) has no stop left to lift
        known = set(self.session.vehicle_ids()) | set(self.session.pending_ids()) if held else set()
        for vid in held:
            try:
                if vid in known and not v.isStopped(vid) and v.getStops(vid):
                    v.replaceStop(vid, 0, "")
            except sumo_errors() as exc:
                raise simulator_fault(self.tracks, frame, exc, vid) from None

    def observe(self) -> None:
        """Record departures and arrivals of the last step (call after each step)."""
        t = self.session.time
        for vid in self.session.departed_ids():
            if vid in self.inserted:
                self.departed_at[vid] = t
        for vid in self.session.arrived_ids():
            if vid in self.inserted:
                self.arrived_at[vid] = t

    def deadline(self, vid: str) -> float:
        """The time (s) by which a vehicle must arrive: its recorded departure plus twice its travel time."""
        dep = self.inserted[vid]
        return dep.frame * FRAME_S + 2.0 * dep.travel_time_s

    def on_time(self) -> list[str]:
        """Inserted vehicles that arrived by their deadline."""
        return [v for v, t in self.arrived_at.items() if t <= self.deadline(v) + 1e-6]

    def route_name(self, vid: str) -> str:
        """A vehicle's route as ``ENTRY->EXIT`` (the first and last edge of its whole matched route)."""
        route = self.routes[self.inserted[vid].track_id]
        assert route is not None  # only matched tracks are inserted
        return f"{route.edges[0]}->{route.edges[-1]}"

    def travel_time_ratio(self, vid: str) -> float | None:
        """SUMO's travel time over the recorded one for an arrived vehicle (``None``: not arrived, or its
        recorded trip is shorter than :data:`MIN_RATIO_TRIP_S`). SUMO's time runs from the recorded departure,
        so a vehicle that waits to be inserted is counted as slower."""
        dep = self.inserted[vid]
        if vid not in self.arrived_at or dep.travel_time_s < MIN_RATIO_TRIP_S:
            return None
        return (self.arrived_at[vid] - dep.frame * FRAME_S) / dep.travel_time_s

    def trips(self) -> dict[str, object]:
        """Arrivals and travel-time ratios, overall and per route (``ENTRY->EXIT``), as ``hctrl replay`` reports
        them: ``vehicles``, ``arrived``, ``arrived_on_time``, ``arrived_on_time_share`` and ``travel_time_ratio``
        (``median``, ``p10``, ``p90`` over the arrived vehicles and how many of them it counts), and
        ``free_travel_time_ratio``, the same over the vehicles that never queued in the recording (:data:`QUEUED_S`),
        and ``held_at_exit``, how many left the recorded area queued and were held to the time they left it
        (:data:`QUEUED_EXIT_M_S`)."""
        groups: dict[str, list[str]] = {}
        for vid in self.inserted:
            groups.setdefault(self.route_name(vid), []).append(vid)
        on_time = set(self.on_time())

        def ratios(vids: list[str]) -> dict[str, object]:
            r = np.array([x for x in map(self.travel_time_ratio, vids) if x is not None])
            q = np.percentile(r, [50, 10, 90]).round(3).tolist() if r.size else [None] * 3
            return {"median": q[0], "p10": q[1], "p90": q[2], "vehicles": int(r.size)}

        def summary(vids: list[str]) -> dict[str, object]:
            n_on = sum(1 for v in vids if v in on_time)
            free = [v for v in vids if self.inserted[v].stood_s < QUEUED_S]
            return {"vehicles": len(vids), "arrived": sum(1 for v in vids if v in self.arrived_at),
                    "arrived_on_time": n_on, "arrived_on_time_share": round(n_on / len(vids), 4) if vids else None,
                    "travel_time_ratio": ratios(vids), "free_travel_time_ratio": ratios(free),
                    "held_at_exit": sum(1 for v in vids if self.inserted[v].exit_s is not None)}

        out = summary(list(self.inserted))
        out["routes"] = {name: summary(groups[name]) for name in sorted(groups)}
        return out
