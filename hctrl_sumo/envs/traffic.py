"""The recorded traffic around the ego: who is kept out, who is handed to SUMO, and where everyone is.

Recorded vehicles that overlap the ego's start box (inflated by ``start_clearance`` metres, and stretched
:data:`START_HEADWAY_S` of the start speed ahead) at any frame of the first ``start_clearance_s`` seconds are
removed from the episode, so no episode starts in (or straight into) a collision. Likewise, a recorded vehicle
whose track begins during the episode (it enters the recorded area, often at the same map edge as the ego) inside
that box is not replayed: it would be born overlapping the ego. A replayed vehicle cannot see the ego: one that
closes in on it from behind in its lane would drive into it, so (``reactive_followers``) such a follower is handed
to SUMO's car-following model on its matched route from then on, as log-replay simulators hand followers to a
car-following model, with the driver calibrated on its own track (:mod:`hctrl_sumo.sim.drivers`), as in reactive
mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hctrl_sumo.dataset.tracks import Tracks
from hctrl_sumo.envs.world import World
from hctrl_sumo.sim.collision import overlaps
from hctrl_sumo.sim.coords import front_to_centre, sumo_angle_to_psi
from hctrl_sumo.sim.drivers import Driver
from hctrl_sumo.sim.reactive import ReactiveTraffic, drivers_for
from hctrl_sumo.sim.replay import VEHICLE_PREFIX, ReplayTraffic

START_HEADWAY_S = 1.0
"""Recorded vehicles within this time headway (s) ahead of the ego's start pose are removed from the episode."""
FOLLOWER_RANGE_M = 25.0
"""A recorded vehicle this close behind the ego (m), in its lane and faster, is handed to SUMO's drivers."""
FOLLOWER_LATERAL_M = 2.5
FOLLOWER_HEADING_DEG = 60.0
YAW_SMOOTHING = 0.7
"""Weight of the previous estimate in each vehicle's exponentially smoothed yaw rate (per 0.1 s frame)."""


@dataclass(frozen=True)
class Clearance:
    """How far the recorded traffic is kept from the ego at the start.

    :param metres: the ego's box is inflated by this on every side.
    :param frames: the start box is kept clear over this many frames after the start frame.
    """

    metres: float
    frames: int


def clearance_box(ego: np.ndarray, size: tuple[float, float], metres: float) -> np.ndarray:
    """The ego's box (x, y, heading, length, width) inflated by ``metres`` and stretched
    :data:`START_HEADWAY_S` of its speed ahead: a car that close is inside every controller's keep-out zone from
    the first step, which no controller could be blamed for."""
    length, width = size
    pad = 2.0 * float(metres)
    x, y, v, h = ego
    ahead = START_HEADWAY_S * v
    return np.array([x + 0.5 * ahead * math.cos(h), y + 0.5 * ahead * math.sin(h), h,
                     length + pad + ahead, width + pad])


def start_clearance(tracks: Tracks, start_frame: int, box: np.ndarray, frames: int) -> list[int]:
    """Track ids of the recorded vehicles overlapping ``box`` at any frame of ``start_frame .. + frames``."""
    out: set[int] = set()
    for f in range(start_frame, start_frame + frames + 1):
        fr = tracks.frame(f) if tracks.first_frame <= f <= tracks.last_frame else None
        if fr is None or len(fr) == 0:
            continue
        boxes = np.column_stack([fr.x, fr.y, fr.psi_rad, fr.length, fr.width])
        out.update(fr.track_id[overlaps(box, boxes)].tolist())
    return sorted(out)


def _track_id(vid: str) -> int:
    return int(vid[len(VEHICLE_PREFIX):])


class TrafficAroundEgo:
    """The recorded traffic of one episode, replayed (``agents="replay"``) or SUMO-driven (``"reactive"``).

    :param world: the scenario's world (its session must be started at the episode's start frame).
    :param recording: the recording. :param start_frame: the episode's first frame.
    :param agents: ``replay`` or ``reactive``.
    :param excluded: track ids kept out of the episode (:func:`start_clearance`).
    :param clearance_m: inflation of the ego's box for vehicles entering during the episode (m).
    :param release_followers: hand replayed followers of the ego to SUMO's car-following model.
    :param yaw_rates: estimate the others' yaw rates (only the ``constant_turn`` predictor reads them).
    :param dt: one frame (s).
    """

    def __init__(self, world: World, recording: Path, start_frame: int, agents: str, excluded: list[int],
                 clearance_m: float, release_followers: bool, yaw_rates: bool, dt: float) -> None:
        self.world = world
        self.recording = recording
        self.replay = agents == "replay"
        tracks = world.tracks(recording)
        self.drivers: dict[int, Driver] = {}
        if self.replay:
            self.recorded: ReplayTraffic | ReactiveTraffic = ReplayTraffic(world.session, tracks, exclude=excluded)
            if release_followers:  # matched and calibrated now (or read from disk), so that no step waits for it
                world.matched_routes(recording)
                self.drivers = drivers_for(world.lane_index(), tracks)
        else:
            self.recorded = ReactiveTraffic(world.session, tracks, world.lane_index(), start_frame=start_frame,
                                           routes=world.matched_routes(recording), exclude=excluded)
        self.clearance_m = clearance_m
        self.release_followers = release_followers and self.replay
        self.yaw_rates = yaw_rates
        self.dt = dt
        self.entry_excluded: list[int] = []
        self._yaw: dict[str, tuple[float, float]] = {}

    def start(self, frame: int) -> None:
        """Put the recorded traffic of the start frame into SUMO (before the episode's first SUMO step)."""
        self.recorded.apply(frame)

    @property
    def tracks(self) -> Tracks:
        """The recording's tracks."""
        return self.recorded.tracks

    def apply(self, frame: int, ego: np.ndarray, size: tuple[float, float]) -> None:
        """Put the recorded traffic of ``frame`` into SUMO (before the step that shows it); in replay, first keep
        out the vehicles born at ``frame`` inside the ego's clearance box."""
        if frame > self.tracks.last_frame:
            return
        if self.replay:
            self._exclude_entering(frame, clearance_box(ego, size, self.clearance_m))
        self.recorded.apply(frame)

    def _exclude_entering(self, frame: int, box: np.ndarray) -> None:
        rows = self.world.births(self.recording).get(int(frame))
        if rows is None:
            return
        t = self.tracks
        boxes = np.column_stack([t.x[rows], t.y[rows], t.psi_rad[rows], t.length[rows], t.width[rows]])
        for tid in t.track_id[rows][overlaps(box, boxes)].tolist():
            if int(tid) in self.recorded.excluded:  # already out (the start box)
                continue
            self.recorded.exclude(int(tid))
            self.entry_excluded.append(int(tid))

    def observe(self, frame: int, ego_id: str) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Every other vehicle after the step that shows ``frame``: SUMO ids, (M, 6) x, y, v, heading, length,
        width of their centres, and yaw rates (rad/s).

        Replayed vehicles are where their recording says; SUMO-driven ones (reactive mode, released followers)
        where SUMO has them."""
        session = self.world.session
        if self.replay:
            traffic = self.recorded
            assert isinstance(traffic, ReplayTraffic)
            fr = self.tracks.frame(frame)
            skip = traffic.excluded | set(traffic.released)
            keep = np.array([t not in skip for t in fr.track_id.tolist()], dtype=bool)
            ids = [f"{VEHICLE_PREFIX}{t}" for t in fr.track_id[keep].tolist()]
            state = np.column_stack([fr.x[keep], fr.y[keep], fr.speed[keep], fr.psi_rad[keep],
                                     fr.length[keep], fr.width[keep]]) if keep.any() else np.zeros((0, 6))
            driven = list(traffic.released.values())
            if driven:
                in_sim = set(session.vehicle_ids())
                driven_ids, driven_state = self._sumo_states([v for v in driven if v in in_sim])
                ids, state = ids + driven_ids, np.vstack([state, driven_state])
        else:
            ids, state = self._sumo_states([v for v in session.vehicle_ids() if v != ego_id])
        return ids, state, self._yaw_rates(ids, state)

    def _sumo_states(self, ids: list[str]) -> tuple[list[str], np.ndarray]:
        tracks = self.tracks
        rows = [tracks.track_rows(_track_id(v)).start for v in ids]
        sizes = np.array([(float(tracks.length[r]), float(tracks.width[r])) for r in rows]).reshape(-1, 2)
        pose = self.world.session.poses(ids)
        x, y = front_to_centre(pose[:, 0], pose[:, 1], pose[:, 2], sizes[:, 0])
        return ids, np.column_stack([x, y, pose[:, 3], sumo_angle_to_psi(pose[:, 2]), sizes])

    def _yaw_rates(self, ids: list[str], state: np.ndarray) -> np.ndarray:
        """Each other vehicle's yaw rate [rad/s] from its heading one frame ago, smoothed over frames (0 on the
        frame it appears); the planners' ``constant_turn`` predictor turns obstacles at this rate (with any
        other predictor nothing reads it, and it stays 0)."""
        if not self.yaw_rates:
            return np.zeros(len(ids))
        previous, current = self._yaw, {}
        rates = np.zeros(len(ids))
        for j, (vid, h) in enumerate(zip(ids, state[:, 3].tolist())):
            if vid in previous:
                h_prev, w_prev = previous[vid]
                w = math.remainder(h - h_prev, math.tau) / self.dt
                rates[j] = YAW_SMOOTHING * w_prev + (1.0 - YAW_SMOOTHING) * w
            current[vid] = (h, float(rates[j]))
        self._yaw = current
        return rates

    def hand_off_followers(self, ego: np.ndarray, size: tuple[float, float], ids: list[str],
                           others: np.ndarray) -> None:
        """Hand replayed vehicles closing in on the ego from behind in its lane to SUMO's car-following model
        (with ``release_followers``), among the others :meth:`observe` read (``ids``, ``others``)."""
        if not self.release_followers or not len(others):
            return
        traffic = self.recorded
        assert isinstance(traffic, ReplayTraffic)
        x, y, v, h = ego
        c, s = math.cos(h), math.sin(h)
        o = others
        dx, dy = o[:, 0] - x, o[:, 1] - y
        lon, lat = c * dx + s * dy, -s * dx + c * dy
        follower = (lon < -0.5 * size[0]) & (lon > -FOLLOWER_RANGE_M) & (np.abs(lat) < FOLLOWER_LATERAL_M) \
            & (np.cos(o[:, 3] - h) > math.cos(math.radians(FOLLOWER_HEADING_DEG))) & (o[:, 2] > v)
        if not follower.any():
            return
        routes = self.world.matched_routes(self.recording)
        for j in np.flatnonzero(follower):
            tid = _track_id(ids[j])
            route = routes.get(tid)
            if route is not None and tid not in traffic.released:
                driver = self.drivers.get(tid)
                traffic.release(tid, route.edges, None if driver is None else driver.params())
