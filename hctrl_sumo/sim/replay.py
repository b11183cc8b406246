"""Recorded vehicles replayed in SUMO: each frame they are placed at their recorded pose with ``moveToXY``.

A :class:`ReplayTraffic` drives the recorded vehicles of one :class:`~hctrl_sumo.dataset.tracks.Tracks` in a
running :class:`~hctrl_sumo.sim.session.SumoSession`. The protocol, frame by frame::

    traffic = ReplayTraffic(sim, tracks)
    for frame in range(a, b + 1):
        traffic.apply(frame)      # enter / place / remove the vehicles of this frame
        sim.step()                # SUMO now shows frame `frame`
        err, missing = traffic.position_errors(frame)

A vehicle enters at its first frame, is placed every step at its front-bumper point with SUMO's angle and its
recorded speed (``keepRoute=2``: SUMO maps it onto the best lane, so its own drivers and detectors see it
there), and leaves after its last frame. :func:`run_recording` runs a whole window and measures it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hctrl_sumo.dataset.tracks import Tracks
from hctrl_sumo.errors import SimulationError, SimulatorFault
from hctrl_sumo.sim.coords import centre_to_front, front_to_centre, psi_to_sumo_angle
from hctrl_sumo.sim.session import SumoSession, sumo_errors

VEHICLE_PREFIX = "rec"
"""SUMO ids of recorded vehicles are ``rec<track_id>``."""
PEDESTRIAN_PREFIX = "ped"
"""SUMO ids of recorded pedestrians/bicycles are ``ped<track_id>``."""
VRU_TYPE = "hctrl_vru"
"""SUMO vehicle type of replayed pedestrians/bicycles: SUMO's bicycle, so its drivers see them on the road."""

_PLACEHOLDER_ROUTE = "hctrl_placeholder"


def vehicle_id(track_id: int, prefix: str = VEHICLE_PREFIX) -> str:
    """The SUMO id of a recorded track."""
    return f"{prefix}{int(track_id)}"


class ReplayTraffic:
    """Replays recorded vehicles with ``moveToXY`` at their recorded front-bumper pose, angle and speed.

    :param session: a started session on the recording's network.
    :param tracks: the recording.
    :param prefix: prefix of the SUMO vehicle ids (default ``"rec"`` for vehicles, ``"ped"`` for a pedestrian file).
    :param exclude: track ids never to insert (e.g. a vehicle overlapping the ego's start pose).

    A pedestrian file's agents are replayed as SUMO bicycles (type :data:`VRU_TYPE`) of their recorded size.
    """

    def __init__(self, session: SumoSession, tracks: Tracks, *, prefix: str | None = None,
                 exclude: Iterable[int] = ()) -> None:
        self.session = session
        self.tracks = tracks
        pedestrians = tracks.kind == "pedestrian"
        self.prefix = prefix if prefix is not None else (PEDESTRIAN_PREFIX if pedestrians else VEHICLE_PREFIX)
        self.type_id = VRU_TYPE if pedestrians else "DEFAULT_VEHTYPE"
        if pedestrians and VRU_TYPE not in session.api.vehicletype.getIDList():
            session.api.vehicletype.copy("DEFAULT_BIKETYPE", VRU_TYPE)
        self.excluded: set[int] = {int(t) for t in exclude}
        self.released: dict[int, str] = {}
        self._present: dict[int, str] = {}
        # Everything SUMO needs per row, computed once for the whole file.
        self._xf, self._yf = centre_to_front(tracks.x, tracks.y, tracks.psi_rad, tracks.length)
        self._angle = psi_to_sumo_angle(tracks.psi_rad)
        self._speed = np.hypot(tracks.vx, tracks.vy)
        self._ensure_placeholder_route()

    def _ensure_placeholder_route(self) -> None:
        # vehicle.add needs a route; moveToXY with keepRoute=2 replaces it by the edge the vehicle is put on.
        if self.session.has_route(_PLACEHOLDER_ROUTE):
            return
        x, y = float(self.tracks.x[0]), float(self.tracks.y[0])
        edge, _, _ = self.session.road_position(x, y)
        self.session.add_route(_PLACEHOLDER_ROUTE, [edge])

    @property
    def present(self) -> dict[int, str]:
        """Track id -> SUMO id of the recorded vehicles now in SUMO."""
        return dict(self._present)

    def exclude(self, track_id: int) -> None:
        """Take a track out of the replay from now on (removed from SUMO if present)."""
        self.excluded.add(int(track_id))
        vid = self._present.pop(int(track_id), None)
        if vid is not None:
            self.session.remove_vehicle(vid, missing_ok=True)

    def release(self, track_id: int, edges: tuple[str, ...] | list[str],
                driver: dict[str, float] | None = None) -> bool:
        """Hand a replayed vehicle to SUMO's driver models from now on, on the rest of ``edges`` (its matched route).

        It is no longer placed, and stays until SUMO has driven it to its route's end. Returns False (and changes
        nothing) while the vehicle is inside a junction or off ``edges``; try again at a later step.

        :param driver: its model parameters from then on (:meth:`SumoSession.set_driver`; e.g. its calibrated
            driver, :meth:`~hctrl_sumo.sim.drivers.Driver.params`); default its type's.
        """
        tid = int(track_id)
        vid = self._present.get(tid)
        if vid is None or tid in self.released:
            return False
        api = self.session.api
        edge = api.vehicle.getRoadID(vid)
        if edge.startswith(":"):  # inside a junction: its route's current edge is the one it came from
            route, index = api.vehicle.getRoute(vid), api.vehicle.getRouteIndex(vid)
            edge = route[index] if 0 <= index < len(route) else ""
        if edge not in edges:
            return False
        try:
            api.vehicle.setRoute(vid, list(edges[list(edges).index(edge):]))
        except sumo_errors():
            return False
        self.session.release_speed(vid)
        if driver:
            self.session.set_driver(vid, driver)
        self.released[tid] = self._present.pop(tid)
        return True

    def apply(self, frame: int) -> None:
        """Make SUMO show ``frame`` after the next step: insert, place and remove the recorded vehicles."""
        rows = self.tracks.rows_at(frame)
        tids = self.tracks.track_id[rows]
        now = set(tids.tolist()) - self.excluded - set(self.released)
        sim = self.session
        for tid in [t for t in self._present if t not in now]:
            sim.remove_vehicle(self._present.pop(tid), missing_ok=True)
        alive = None
        placed: list[int] = []
        ids: list[str] = []
        for r, tid in zip(rows.tolist(), tids.tolist()):
            if tid in self.excluded or tid in self.released:
                continue
            vid = self._present.get(tid)
            if vid is None:
                vid = vehicle_id(tid, self.prefix)
                if alive is None:
                    alive = set(sim.vehicle_ids()) | set(sim.pending_ids())
                if vid not in alive:
                    sim.add_vehicle(vid, _PLACEHOLDER_ROUTE, type_id=self.type_id, depart_speed=float(self._speed[r]),
                                    length=float(self.tracks.length[r]), width=float(self.tracks.width[r]))
                self._present[tid] = vid
            placed.append(r)
            ids.append(vid)
        sim.move_many(ids, self._xf[placed], self._yf[placed], self._angle[placed], self._speed[placed])

    def position_errors(self, frame: int) -> tuple[np.ndarray, int]:
        """Distances (m) between SUMO's centre and the recorded centre of each vehicle of ``frame``, and how many
        vehicles of the frame are absent from SUMO. Call after the step that shows ``frame``."""
        rows = self.tracks.rows_at(frame)
        keep = np.array([t not in self.excluded and t not in self.released
                         for t in self.tracks.track_id[rows].tolist()], dtype=bool)
        rows = rows[keep] if rows.size else rows
        in_sim = set(self.session.vehicle_ids())
        vids = [vehicle_id(t, self.prefix) for t in self.tracks.track_id[rows].tolist()]
        there = np.array([v in in_sim for v in vids], dtype=bool)
        found = [v for v, ok in zip(vids, there) if ok]
        if not found:
            return np.empty(0), int(len(vids))
        pose = self.session.poses(found)
        r = rows[there]
        xc, yc = front_to_centre(pose[:, 0], pose[:, 1], pose[:, 2], self.tracks.length[r])
        return np.hypot(xc - self.tracks.x[r], yc - self.tracks.y[r]), int(len(vids) - len(found))


@dataclass
class RunReport:
    """What :func:`run_recording` measured (the ``hctrl replay --json`` object).

    :param frames: frames simulated. :param vehicles: recorded vehicles that appeared in the window.
    :param position_error_m: ``{"median", "max"}`` of SUMO's centre vs the recorded centre (replay only).
    :param missing_vehicle_frames: recorded vehicle-frames absent in SUMO (replay only).
    :param collisions: distinct vehicle pairs SUMO reported colliding.
    :param sim_steps_per_s: simulated steps per wall second, recorded traffic included.
    :param bare_sumo_steps_per_s: the same network stepped the same number of times with no vehicles moved.
    """

    agents: str
    frames: int
    vehicles: int
    position_error_m: dict[str, float | None]
    missing_vehicle_frames: int
    collisions: int
    sim_steps_per_s: float
    bare_sumo_steps_per_s: float
    extra: dict[str, object] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """The report as a JSON-ready dict."""
        out: dict[str, object] = {
            "agents": self.agents, "frames": self.frames, "vehicles": self.vehicles,
            "position_error_m": self.position_error_m, "missing_vehicle_frames": self.missing_vehicle_frames,
            "collisions": self.collisions, "sim_steps_per_s": round(self.sim_steps_per_s, 1),
            "bare_sumo_steps_per_s": round(self.bare_sumo_steps_per_s, 1),
        }
        out.update(self.extra)
        return out


def bare_steps_per_s(net_file: str, steps: int, seed: int = 0) -> float:
    """Steps per second of SUMO alone on ``net_file`` (no vehicles), over ``steps`` steps."""
    with SumoSession(net_file, seed=seed) as sim:
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.step()
        return steps / max(time.perf_counter() - t0, 1e-9)


def simulator_fault(tracks: Tracks, frame: int, exc: BaseException, vehicle: str | None = None) -> SimulatorFault:
    """SUMO's refusal or failure on valid input as one line: the vehicle (where known), the recording, the frame
    and SUMO's own message."""
    who = f"vehicle {vehicle} of " if vehicle else ""
    said = " ".join(str(exc).split()) or type(exc).__name__
    return SimulatorFault(f"SUMO failed on {who}recording {Path(str(tracks.path)).name}, frame {frame}: {said}")


def check_frames(tracks: Tracks, frames: tuple[int, int] | None) -> tuple[int, int]:
    """The frame window ``(first, last)`` to run, checked against the recording (default: all of it)."""
    if frames is None:
        return tracks.first_frame, tracks.last_frame
    a, b = frames
    if a > b or a < tracks.first_frame or b > tracks.last_frame:
        raise SimulationError(
            f"{tracks.path}: frames {a}:{b} out of range (the recording has frames {tracks.first_frame}:{tracks.last_frame})")
    return a, b


def run_replay(net_file: str, tracks: Tracks, frames: tuple[int, int] | None = None, seed: int = 0,
               pedestrians: Tracks | None = None) -> RunReport:
    """Replay ``tracks`` on ``net_file`` over ``frames`` (inclusive; default all) and measure fidelity and speed.

    :param pedestrians: the recording's pedestrian/bicycle file, replayed alongside when given; its agents
        count in ``vehicles``, the position errors and the missing frames.
    """
    a, b = check_frames(tracks, frames)
    errors: list[np.ndarray] = []
    missing = off_road = 0
    pairs: set[frozenset[str]] = set()
    seen: set[str] = set()
    with SumoSession(net_file, seed=seed, begin=(a - 1) * 0.1) as sim:
        groups = [ReplayTraffic(sim, tracks)]
        if pedestrians is not None:
            groups.append(ReplayTraffic(sim, pedestrians))
        t0 = time.perf_counter()
        frame = a
        try:
            for frame in range(a, b + 1):
                for traffic in groups:
                    traffic.apply(frame)
                sim.step()
                for traffic in groups:
                    err, miss = traffic.position_errors(frame)
                    errors.append(err)
                    missing += miss
                    present = traffic.present.values()
                    off_road += sum(1 for lane in sim.lane_ids(present) if not lane)
                    seen.update(present)
                pairs.update(frozenset((c.collider, c.victim)) for c in sim.collisions())
        except sumo_errors() as exc:
            raise simulator_fault(tracks, frame, exc) from None
        elapsed = time.perf_counter() - t0
    steps = b - a + 1
    all_err = np.concatenate(errors) if errors else np.empty(0)
    stats = {"median": round(float(np.median(all_err)), 4), "max": round(float(np.max(all_err)), 4)} if all_err.size else {"median": None, "max": None}
    return RunReport("replay", steps, len(seen), stats, missing, len(pairs), steps / max(elapsed, 1e-9),
                     bare_steps_per_s(net_file, steps, seed), {"off_network_vehicle_frames": off_road})
