"""The coordinator environment: a highway-env ``AbstractEnv`` over SUMO with recorded traffic.

Every coordinator step (``policy_frequency``, default 1 Hz) the agent picks one controller of the bank
(``Discrete(n)``); that controller then drives the ego for ``simulation_frequency / policy_frequency`` steps of
0.1 s, replanning at every step. At every 0.1 s step the ego's kinematic-bicycle state is advanced, mirrored into
SUMO (so SUMO-driven traffic sees it), the recorded traffic is advanced one frame (replayed with ``moveToXY`` or
driven by SUMO), and the ego's box is checked against every other vehicle's.

The road is a highway-env ``RoadNetwork`` of ``PolyLane`` built from the converted SUMO lanes, and the other
vehicles are highway-env vehicles synchronised from SUMO at every coordinator step, so highway-env observation
types and its ``EnvViewer`` work unchanged. ``rgb_array`` frames are returned north-up (highway-env draws y
downwards; the image is flipped so that the map looks as it does in SUMO and in the dataset's plots).

Episode start: a recording of the requested split, a start frame drawn from the scenario's window, a task drawn
among the configured ones that the map offers, one of that task's routes, and the ego at the route's entry at
the map's edge with Gaussian noise on position, heading and speed. The start speed is the median speed of the
recorded vehicles entering on that route's entry lanelet in that recording, and no more than the speed of the
recorded vehicle ahead of the ego in its lane, if one is within 40 m. Recorded vehicles that overlap the
ego's start box (inflated by ``start_clearance`` metres, and stretched one second of the start speed ahead) at any frame of the first ``start_clearance_s`` seconds
are removed from the episode, so no episode starts in (or straight into) a collision. Likewise, a recorded
vehicle whose track begins during the episode (it enters the recorded area, often at the same map edge as the
ego) inside the ego's box inflated the same way is not replayed: it would be born overlapping the ego. A replayed vehicle cannot
see the ego: one that closes in on it from behind in its lane would drive into it, so (``reactive_followers``,
default on) such a follower is handed to SUMO's car-following model on its matched route from then on, as
log-replay simulators hand followers to a car-following model. The controllers are not
given followers (vehicles behind the ego's rear heading its way) as obstacles: avoiding the ego is theirs to do,
and a replayed follower that does not is still a collision.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.observation import observation_factory
from highway_env.road.road import Road
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle

from hctrl_sumo.dataset.scenario import Scenario, load_scenario
from hctrl_sumo.dataset.tracks import Tracks, load_tracks
from hctrl_sumo.envs.action import ControllerAction
from hctrl_sumo.envs.observation import EGO_FEATURES, CoordinatorObservation
from hctrl_sumo.envs.plans import BankPlans
from hctrl_sumo.envs.road import road_network_from_net
from hctrl_sumo.errors import ConfigError, SimulationError
from hctrl_sumo.maps.lanelet_map import load_map
from hctrl_sumo.maps.routes import TaskRoute, start_pose, task_routes
from hctrl_sumo.planning.bank import ControllerBank, load_bank
from hctrl_sumo.planning.scene import ReferencePath, Scene
from hctrl_sumo.sim.collision import ego_contact, overlaps
from hctrl_sumo.sim.coords import centre_to_front, front_to_centre, psi_to_sumo_angle, sumo_angle_to_psi
from hctrl_sumo.sim.network import NetworkFiles, network_for
from hctrl_sumo.sim.matching import LaneIndex
from hctrl_sumo.sim.reactive import ReactiveTraffic, match_tracks
from hctrl_sumo.sim.replay import VEHICLE_PREFIX, ReplayTraffic
from hctrl_sumo.sim.session import SumoSession
from hctrl_sumo.vehicle.bicycle import step as bicycle_step

EGO_ID = "ego"
TASK_NAMES = ("left", "right", "straight", "uturn")
SUBSTEP_KEYS = ("t", "x", "y", "v", "psi", "accel", "steer", "ttc")
TTC_HORIZON_S = 5.0
"""Time-to-collision looks this far ahead (s); beyond it the TTC is ``inf``."""
TTC_RESOLUTION_S = 0.1
FOLLOWER_RANGE_M = 25.0
"""A recorded vehicle this close behind the ego (m), in its lane and faster, is handed to SUMO's drivers."""
FOLLOWER_LATERAL_M = 2.5
FOLLOWER_HEADING_DEG = 60.0
START_HEADWAY_S = 1.0
"""Recorded vehicles within this time headway (s) ahead of the ego's start pose are removed from the episode."""
LEADER_RANGE_M = 40.0
"""The ego starts no faster than a recorded vehicle this close ahead of it in its lane (m)."""
YAW_SMOOTHING = 0.7
"""Weight of the previous estimate in each vehicle's exponentially smoothed yaw rate (per 0.1 s frame)."""

_NESTED = ("observation", "action", "reward", "ego_noise")
_REWARD_KEYS = ("progress", "completion", "collision", "failure", "offroad", "switch")
_NOISE_KEYS = ("lateral_std", "longitudinal_std", "heading_std", "speed_std")
MAX_START_LATERAL_M = 0.4
"""The start's lateral noise is clipped to this (m), so the ego starts inside its lane."""


@dataclass
class _World:
    """What stays fixed for a scenario: map, routes, network, road, bank, SUMO session."""

    key: tuple[Any, ...]
    scenario: Scenario
    routes: list[TaskRoute]
    paths: list[ReferencePath]
    route_edges: list[list[str]]
    network: NetworkFiles
    road_network: Any
    bank: ControllerBank
    session: SumoSession


def _route_edges(route: TaskRoute, lanelet_lanes: dict[int, list[str]]) -> list[str]:
    edges: list[str] = []
    for lid in route.lanelet_ids:
        for lane in lanelet_lanes.get(int(lid), []):
            if lane.startswith(":"):
                continue
            edge = lane.rsplit("_", 1)[0]
            if not edges or edges[-1] != edge:
                edges.append(edge)
    return edges


class CoordinatorEnv(AbstractEnv):
    """H-CtRL's coordinator POMDP over SUMO; see the module docstring and :meth:`default_config`."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 1}
    """``render_fps``: frames per second of simulated time, so that recorded videos play at real time (one frame
    per coordinator step; with highway-env's ``set_record_video_wrapper``, one per 0.1 s sub-step)."""

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self._world: _World | None = None
        self._tracks: dict[Path, Tracks] = {}
        self._entry_speeds: dict[tuple[Path, int], float] = {}
        self._routes_cache: dict[Path, dict[int, Any]] = {}
        self._index: LaneIndex | None = None
        self.ego_state = np.zeros(4)
        self.others_state = np.zeros((0, 6))
        self.others_ids: list[str] = []
        self.others_yaw_rate = np.zeros(0)
        self._yaw: dict[str, tuple[float, float]] = {}
        self._births: dict[Path, dict[int, np.ndarray]] = {}
        self.entry_excluded: list[int] = []
        self.plans: BankPlans | None = None
        self.task = "straight"
        self.progress = 0.0
        super().__init__(config, render_mode)
        self.update_metadata()  # before a RecordVideo wrapper reads it

    # -- configuration ------------------------------------------------------------------------------------

    @classmethod
    def default_config(cls) -> dict:
        """Defaults (units in brackets).

        - ``scenario``: bundled spec name (``intersection``, ``roundabout``) or a scenario of ``dataset_dir``.
        - ``dataset_dir``: an INTERACTION folder in the official layout, or None for the bundled data.
        - ``split``: ``train`` or ``test`` recordings. ``agents``: ``replay`` or ``reactive``.
        - ``fold``: None, or a track-file number K: leave-one-recording-out, recording K is the test split and the
          scenario's other recordings the training split.
        - ``controllers``: controller-bank spec (path or bundled name, default ``cilqr9``).
        - ``ego_driver``: ``cilqr`` (the chosen controller drives) or ``sumo`` (SUMO's default driver drives
          the ego on the same route; the action is ignored).
        - ``simulation_frequency`` 10 [Hz], ``policy_frequency`` 1 [Hz] (p = 10), ``duration`` 50 [s].
        - ``tasks``: tasks to draw from (default left, right, straight).
        - ``observation``: :class:`~hctrl_sumo.envs.observation.CoordinatorObservation` (default: the paper's,
          k = 8 within 50 m; ``controller``, ``route_frame`` and ``time`` add ego features; a partial table keeps
          the other keys) or any highway-env type (replaces the table).
        - ``reward``: ``progress`` (for the whole route), ``completion`` bonus, penalties ``collision``,
          ``failure`` (controller failure), ``offroad``, and ``switch``, added each time the coordinator changes
          controller (a deliberation cost for training; 0, the paper's reward, by default).
        - ``ego_noise``: start perturbation std: ``lateral_std`` [m] (clipped to +-0.4 m, inside the lane),
          ``longitudinal_std`` [m] (folded forward, into the map), ``heading_std`` [rad], ``speed_std`` [m/s].
        - ``planner_obstacles``: nearest vehicles given to the controller (default 8).
        - ``reactive_followers``: in replay mode, hand a recorded vehicle that closes in on the ego from behind
          in its lane to SUMO's car-following model (on its matched route) instead of replaying it into the ego.
        - ``offroad_distance`` [m]: lateral distance from the route centreline that counts as leaving the road.
        - ``completion_distance`` [m]: the episode completes this close to the route's end.
        - ``start_clearance`` [m], ``start_clearance_s`` [s]: recorded vehicles that overlap the ego's start box
          inflated by ``start_clearance`` within the first ``start_clearance_s`` are removed from the episode
          (they would run into the ego before it could move).
        - ``default_start_speed`` [m/s]: start speed where no recorded vehicle entered on the route's entry.
        """
        config = super().default_config()
        utils.update_config(config, {
            "scenario": "roundabout",
            "dataset_dir": None,
            "split": "train",
            "fold": None,
            "agents": "replay",
            "controllers": "cilqr9",
            "ego_driver": "cilqr",
            "simulation_frequency": 10,
            "policy_frequency": 1,
            "duration": 50.0,
            "tasks": ["left", "right", "straight"],
            "observation": {"type": "Coordinator", "vehicles_count": 8, "perception_distance": 50.0,
                            "controller": False, "route_frame": False, "time": False, "plans": False},
            "action": {"type": "ControllerBank"},
            "reward": {"progress": 10.0, "completion": 5.0, "collision": -20.0, "failure": -20.0,
                       "offroad": -20.0, "switch": 0.0},
            "ego_noise": {"lateral_std": 0.2, "longitudinal_std": 1.0, "heading_std": 0.03, "speed_std": 0.5},
            "planner_obstacles": 8,
            "offroad_distance": 3.0,
            "completion_distance": 2.0,
            "reactive_followers": True,
            "start_clearance": 1.0,
            "start_clearance_s": 3.0,
            "default_start_speed": 5.0,
            "sumo_seed": 0,
            "screen_width": 600,
            "screen_height": 600,
            "centering_position": [0.5, 0.5],
            "scaling": 3.0,
        })
        return config

    def configure(self, config: dict | None) -> None:
        if config:
            defaults = self.default_config()
            unknown = sorted(set(config) - set(defaults))
            if unknown:
                raise ConfigError(f"config: unknown key '{unknown[0]}' (expected one of: {', '.join(defaults)})")
            merged = copy.deepcopy(config)
            for key in ("reward", "ego_noise"):
                if key in merged:
                    if not isinstance(merged[key], dict):
                        raise ConfigError(f"config: '{key}' must be a table, got {merged[key]!r}")
                    allowed = _REWARD_KEYS if key == "reward" else _NOISE_KEYS
                    bad = sorted(set(merged[key]) - set(allowed))
                    if bad:
                        raise ConfigError(f"config: unknown key '{key}.{bad[0]}' (expected one of: {', '.join(allowed)})")
                    merged[key] = {**self.config.get(key, defaults[key]), **merged[key]}
            obs = merged.get("observation")
            if isinstance(obs, dict) and obs.get("type", "Coordinator") == "Coordinator":
                # a partial Coordinator table keeps the other keys; another highway-env type replaces it whole
                merged["observation"] = {**self.config.get("observation", defaults["observation"]), **obs}
            config = merged
        super().configure(config)
        self._check_config()

    def _check_config(self) -> None:
        c = self.config
        choices = {"split": ("train", "test"), "agents": ("replay", "reactive"), "ego_driver": ("cilqr", "sumo")}
        for key, allowed in choices.items():
            if c[key] not in allowed:
                raise ConfigError(f"config: '{key}' must be one of {', '.join(allowed)}, got {c[key]!r}")
        for key in ("simulation_frequency", "policy_frequency", "duration", "planner_obstacles",
                    "offroad_distance", "completion_distance"):
            value = c[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value):
                raise ConfigError(f"config: '{key}' must be a positive number, got {value!r}")
        fold = c["fold"]
        if fold is not None and (isinstance(fold, bool) or not isinstance(fold, int) or fold < 0):
            raise ConfigError(f"config: 'fold' must be a track-file number >= 0 or None, got {fold!r}")
        if c["simulation_frequency"] % c["policy_frequency"]:
            raise ConfigError("config: 'simulation_frequency' must be a multiple of 'policy_frequency'")
        if not c["tasks"] or any(t not in TASK_NAMES for t in c["tasks"]):
            raise ConfigError(f"config: 'tasks' must be a non-empty list among {', '.join(TASK_NAMES)}, got {c['tasks']!r}")
        obs = c["observation"]
        if not isinstance(obs, dict):
            raise ConfigError(f"config: 'observation' must be a table, got {obs!r}")
        if obs.get("type") == "Coordinator":
            for key in EGO_FEATURES:
                if not isinstance(obs.get(key, False), bool):
                    raise ConfigError(f"config: 'observation.{key}' must be true or false, got {obs[key]!r}")
        for key in ("reward", "ego_noise"):
            for sub, value in c[key].items():
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ConfigError(f"config: '{key}.{sub}' must be a number, got {value!r}")
                if key == "ego_noise" and value < 0:
                    raise ConfigError(f"config: 'ego_noise.{sub}' must be >= 0, got {value!r}")

    # -- static world -------------------------------------------------------------------------------------

    def _world_key(self) -> tuple[Any, ...]:
        c = self.config
        return (c["scenario"], str(c["dataset_dir"]), c["fold"], str(c["controllers"]), int(c["sumo_seed"]))

    def _ensure_world(self) -> _World:
        key = self._world_key()
        if self._world is not None and self._world.key == key:
            return self._world
        self._close_world()
        c = self.config
        scenario = load_scenario(c["scenario"], c["dataset_dir"])
        if c["fold"] is not None:
            scenario = scenario.fold(c["fold"])
        lmap = load_map(scenario.map_path)
        routes = task_routes(lmap)
        network = network_for(scenario.map_path)
        lanes = network.lanelet_lanes()
        bank = load_bank(c["controllers"])
        session = SumoSession(network.net, seed=int(c["sumo_seed"]), step_length=1.0 / c["simulation_frequency"])
        self._world = _World(
            key=key, scenario=scenario, routes=routes,
            paths=[ReferencePath(r.centerline, r.s) for r in routes],
            route_edges=[_route_edges(r, lanes) for r in routes],
            network=network, road_network=road_network_from_net(network.net), bank=bank, session=session,
        )
        self._tracks.clear()
        self._entry_speeds.clear()
        self._routes_cache.clear()
        self._index = None
        return self._world

    def _close_world(self) -> None:
        if self._world is not None:
            self._world.session.close()
            self._world = None

    @property
    def bank(self) -> ControllerBank:
        """The controller bank (the action space is ``Discrete(len(bank))``)."""
        return self._ensure_world().bank

    @property
    def routes(self) -> list[TaskRoute]:
        """The map's task routes."""
        return self._ensure_world().routes

    def define_spaces(self) -> None:
        self._ensure_world()
        obs_config = dict(self.config["observation"])
        if obs_config.get("type") == "Coordinator":
            self.observation_type = CoordinatorObservation(self, **obs_config)
        else:
            self.observation_type = observation_factory(self, obs_config)
        act_config = dict(self.config["action"])
        if act_config.get("type") != "ControllerBank":
            raise ConfigError(f"config: 'action.type' must be ControllerBank, got {act_config.get('type')!r}")
        self.action_type = ControllerAction(self, **act_config)
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # -- episode start ------------------------------------------------------------------------------------

    def _lane_index(self) -> LaneIndex:
        if self._index is None:
            self._index = LaneIndex.from_file(self._world.network.net)
        return self._index

    def _matched_routes(self, path: Path, tracks: Tracks) -> dict[int, Any]:
        if path not in self._routes_cache:
            self._routes_cache[path] = match_tracks(self._lane_index(), tracks)
        return self._routes_cache[path]

    def _tracks_for(self, path: Path) -> Tracks:
        if path not in self._tracks:
            self._tracks[path] = load_tracks(path, self._world.network.extent())
        return self._tracks[path]

    def _entry_speed(self, path: Path, tracks: Tracks, route: TaskRoute) -> float:
        key = (path, route.entry_id)
        if key not in self._entry_speeds:
            pose = route.point_at(0.0)
            # first row of every track, and whether it starts near the entry heading the route's way
            starts = np.flatnonzero(np.r_[True, np.diff(tracks.track_id) != 0])
            near = (np.hypot(tracks.x[starts] - pose[0], tracks.y[starts] - pose[1]) < 15.0) & (
                np.cos(tracks.psi_rad[starts] - pose[2]) > math.cos(math.radians(30)))
            speeds = np.hypot(tracks.vx[starts[near]], tracks.vy[starts[near]])
            self._entry_speeds[key] = float(np.median(speeds)) if speeds.size else float(self.config["default_start_speed"])
        return self._entry_speeds[key]

    def _reset(self) -> None:
        world = self._ensure_world()
        c = self.config
        rng = self.np_random
        scenario = world.scenario
        recordings = scenario.recordings(c["split"])
        self.recording = Path(recordings[int(rng.integers(len(recordings)))])
        tracks = self._tracks_for(self.recording)
        self.frames_per_step = int(c["simulation_frequency"] // c["policy_frequency"])
        horizon_frames = int(round(c["duration"] * c["simulation_frequency"]))
        lo, hi = scenario.start_window(tracks, horizon_frames, c["split"])
        self.start_frame = int(rng.integers(lo, hi + 1))
        self.frame = self.start_frame

        available = [t for t in c["tasks"] if any(r.task == t for r in world.routes)]
        if not available:
            raise ConfigError(f"config: the map of scenario '{c['scenario']}' has no route for tasks {c['tasks']}")
        self.task = available[int(rng.integers(len(available)))]
        candidates = [i for i, r in enumerate(world.routes) if r.task == self.task]
        self.route_index = candidates[int(rng.integers(len(candidates)))]
        route = world.routes[self.route_index]
        self.route = route
        self.path = world.paths[self.route_index]

        noise = c["ego_noise"]
        x0, y0, h0 = start_pose(route)
        lateral = float(np.clip(rng.normal(0.0, noise["lateral_std"]), -MAX_START_LATERAL_M, MAX_START_LATERAL_M))
        longitudinal = abs(float(rng.normal(0.0, noise["longitudinal_std"])))
        x0 += longitudinal * math.cos(h0) - lateral * math.sin(h0)
        y0 += longitudinal * math.sin(h0) + lateral * math.cos(h0)
        h0 += float(rng.normal(0.0, noise["heading_std"]))
        v0 = max(0.0, self._entry_speed(self.recording, tracks, route) + float(rng.normal(0.0, noise["speed_std"])))
        v0 = min(v0, self._leader_speed(tracks, x0, y0, h0))
        self.ego_state = np.array([x0, y0, v0, h0])

        vehicle = world.bank.vehicle
        self.ego_size = (float(vehicle.length), float(vehicle.width))
        excluded = self._overlapping_tracks(tracks)
        self.entry_excluded = []

        session = world.session
        session.close()
        session.begin = (self.start_frame - 1) / c["simulation_frequency"]
        session.start()
        if c["agents"] == "replay":
            self.traffic = ReplayTraffic(session, tracks, exclude=excluded)
            if c["reactive_followers"]:  # matched now (or read from disk), so that no step waits for it
                self._matched_routes(self.recording, tracks)
        else:
            self.traffic = ReactiveTraffic(session, tracks, self._lane_index(), start_frame=self.start_frame,
                                           routes=self._matched_routes(self.recording, tracks), exclude=excluded)
        edges = world.route_edges[self.route_index]
        session.add_route("ego_route", edges)
        self._add_ego(session)
        self.traffic.apply(self.frame)
        session.step()
        self._yaw = {}
        self._read_others()
        world.bank.reset()
        obs_config = c["observation"]
        wants_plans = obs_config.get("type") == "Coordinator" and obs_config.get("plans", False)
        self.plans = BankPlans(world.bank) if wants_plans and c["ego_driver"] == "cilqr" else None

        self.s_progress, self.lateral = route.project(self.ego_state[:2])
        self.s_start = self.s_progress
        self.progress = 0.0
        self.crashed = self.completed = self.offroad = False
        self.failure: str | None = None
        self.last_rewards = {k: 0.0 for k in _REWARD_KEYS}
        self.substeps = {k: np.zeros(0) for k in SUBSTEP_KEYS}
        self.elapsed = 0.0
        self._prev_accel = 0.0
        self._last_choice: int | None = None
        self.switched = False
        self._build_road()

    def _leader_speed(self, tracks: Tracks, x: float, y: float, h: float) -> float:
        """The speed of the nearest recorded vehicle ahead in the ego's lane at the start frame (``inf`` if none
        within ``LEADER_RANGE_M``): the ego enters no faster than the car it follows, as the traffic does."""
        fr = tracks.frame(self.start_frame)
        if len(fr) == 0:
            return math.inf
        c, s = math.cos(h), math.sin(h)
        lon = (fr.x - x) * c + (fr.y - y) * s
        lat = -(fr.x - x) * s + (fr.y - y) * c
        ahead = (lon > 0) & (lon < LEADER_RANGE_M) & (np.abs(lat) < FOLLOWER_LATERAL_M) & (np.cos(fr.psi_rad - h) > 0.5)
        return float(fr.speed[ahead][np.argmin(lon[ahead])]) if ahead.any() else math.inf

    def _overlapping_tracks(self, tracks: Tracks) -> list[int]:
        # The box reaches one second of the start speed ahead: a car that close is inside every controller's
        # keep-out zone from the first step, which no controller could be blamed for.
        ego_box = self._ego_clearance_box()
        out: set[int] = set()
        last = self.start_frame + int(round(self.config["start_clearance_s"] * self.config["simulation_frequency"]))
        for f in range(self.start_frame, last + 1):
            fr = tracks.frame(f) if tracks.first_frame <= f <= tracks.last_frame else None
            if fr is None or len(fr) == 0:
                continue
            boxes = np.column_stack([fr.x, fr.y, fr.psi_rad, fr.length, fr.width])
            out.update(fr.track_id[overlaps(ego_box, boxes)].tolist())
        return sorted(out)

    def _ego_clearance_box(self) -> np.ndarray:
        """The ego's box inflated by ``start_clearance`` and stretched one second of its speed ahead."""
        length, width = self.ego_size
        pad = 2.0 * float(self.config["start_clearance"])
        x, y, v, h = self.ego_state
        ahead = START_HEADWAY_S * v
        return np.array([x + 0.5 * ahead * math.cos(h), y + 0.5 * ahead * math.sin(h), h,
                         length + pad + ahead, width + pad])

    def _births_for(self, path: Path, tracks: Tracks) -> dict[int, np.ndarray]:
        """Frame -> rows of the recording where a track begins (cached per recording)."""
        if path not in self._births:
            first = np.ones(len(tracks.track_id), dtype=bool)
            first[1:] = tracks.track_id[1:] != tracks.track_id[:-1]  # rows are sorted by (track_id, frame_id)
            rows = np.flatnonzero(first)
            frames = tracks.frame_id[rows]
            self._births[path] = {int(f): rows[frames == f] for f in np.unique(frames)}
        return self._births[path]

    def _exclude_entering(self, frame: int) -> None:
        """Keep out of the replay the recorded vehicles that begin at ``frame`` overlapping the ego's box."""
        rows = self._births_for(self.recording, self.traffic.tracks).get(int(frame))
        if rows is None:
            return
        t = self.traffic.tracks
        boxes = np.column_stack([t.x[rows], t.y[rows], t.psi_rad[rows], t.length[rows], t.width[rows]])
        for tid in t.track_id[rows][overlaps(self._ego_clearance_box(), boxes)].tolist():
            if int(tid) in self.traffic.excluded:  # already out (the start box)
                continue
            self.traffic.exclude(int(tid))
            self.entry_excluded.append(int(tid))

    def _add_ego(self, session: SumoSession) -> None:
        length, width = self.ego_size
        x, y, v, h = self.ego_state
        if self.config["ego_driver"] == "sumo":
            edge, pos, lane = session.road_position(x, y)
            start_edge = self._world.route_edges[self.route_index][0]
            depart_pos = pos + 0.5 * length if edge == start_edge else "base"
            session.add_vehicle(EGO_ID, "ego_route", depart_speed=float(v), depart_pos=depart_pos,
                                length=length, width=width)
        else:
            session.add_vehicle(EGO_ID, "ego_route", depart_speed=float(v), length=length, width=width)
            self._mirror_ego(session)

    def _mirror_ego(self, session: SumoSession) -> None:
        x, y, v, h = self.ego_state
        xf, yf = centre_to_front(x, y, h, self.ego_size[0])
        session.move_to_xy(EGO_ID, float(xf), float(yf), float(psi_to_sumo_angle(h)), speed=float(v))

    def _read_others(self) -> None:
        """Current poses of every other vehicle: (M, 6) x, y, v, heading, length, width (centres).

        Replayed vehicles are where their recording says; SUMO-driven ones (reactive mode, released followers)
        where SUMO has them."""
        if self.config["agents"] == "replay":
            fr = self.traffic.tracks.frame(self.frame)
            skip = self.traffic.excluded | set(self.traffic.released)
            keep = np.array([t not in skip for t in fr.track_id.tolist()], dtype=bool)
            ids = [f"{VEHICLE_PREFIX}{t}" for t in fr.track_id[keep].tolist()]
            state = np.column_stack([fr.x[keep], fr.y[keep], fr.speed[keep], fr.psi_rad[keep],
                                     fr.length[keep], fr.width[keep]]) if keep.any() else np.zeros((0, 6))
            driven = list(self.traffic.released.values())
            if driven:
                in_sim = set(self._world.session.vehicle_ids())
                driven_ids, driven_state = self._sumo_states([v for v in driven if v in in_sim])
                ids, state = ids + driven_ids, np.vstack([state, driven_state])
            self.others_ids, self.others_state = ids, state
        else:
            session = self._world.session
            self.others_ids, self.others_state = self._sumo_states([v for v in session.vehicle_ids() if v != EGO_ID])
        self._update_yaw_rates()

    def _update_yaw_rates(self) -> None:
        """Each other vehicle's yaw rate [rad/s] from its heading one frame ago, smoothed over frames (0 on the
        frame it appears); the planners' ``constant_turn`` predictor turns obstacles at this rate (with any
        other predictor nothing reads it, and it stays 0)."""
        if self._world.bank.spec.solver.predictor != "constant_turn":
            self.others_yaw_rate = np.zeros(len(self.others_ids))
            return
        dt = 1.0 / self.config["simulation_frequency"]
        previous, current = self._yaw, {}
        rates = np.zeros(len(self.others_ids))
        for j, (vid, h) in enumerate(zip(self.others_ids, self.others_state[:, 3].tolist())):
            if vid in previous:
                h_prev, w_prev = previous[vid]
                w = math.remainder(h - h_prev, math.tau) / dt
                rates[j] = YAW_SMOOTHING * w_prev + (1.0 - YAW_SMOOTHING) * w
            current[vid] = (h, float(rates[j]))
        self._yaw, self.others_yaw_rate = current, rates

    def _sumo_states(self, ids: list[str]) -> tuple[list[str], np.ndarray]:
        tracks = self.traffic.tracks
        sizes = np.array([self._track_size(tracks, v) for v in ids]).reshape(-1, 2)
        pose = self._world.session.poses(ids)
        x, y = front_to_centre(pose[:, 0], pose[:, 1], pose[:, 2], sizes[:, 0])
        return ids, np.column_stack([x, y, pose[:, 3], sumo_angle_to_psi(pose[:, 2]), sizes])

    def _release_followers(self) -> None:
        """Hand replayed vehicles closing in on the ego from behind in its lane to SUMO's car-following model."""
        if not self.config["reactive_followers"] or not len(self.others_state):
            return
        x, y, v, h = self.ego_state
        c, s = math.cos(h), math.sin(h)
        o = self.others_state
        dx, dy = o[:, 0] - x, o[:, 1] - y
        lon, lat = c * dx + s * dy, -s * dx + c * dy
        follower = (lon < -0.5 * self.ego_size[0]) & (lon > -FOLLOWER_RANGE_M) & (np.abs(lat) < FOLLOWER_LATERAL_M) \
            & (np.cos(o[:, 3] - h) > math.cos(math.radians(FOLLOWER_HEADING_DEG))) & (o[:, 2] > v)
        if not follower.any():
            return
        routes = self._matched_routes(self.recording, self.traffic.tracks)
        for j in np.flatnonzero(follower):
            vid = self.others_ids[j]
            tid = int(vid[len(VEHICLE_PREFIX):])
            route = routes.get(tid)
            if route is not None and tid not in self.traffic.released:
                self.traffic.release(tid, route.edges)

    @staticmethod
    def _track_size(tracks: Tracks, vid: str) -> tuple[float, float]:
        s = tracks.track_rows(int(vid[len(VEHICLE_PREFIX):]))
        return float(tracks.length[s.start]), float(tracks.width[s.start])

    # -- stepping -----------------------------------------------------------------------------------------

    def _scene(self) -> Scene:
        others, rates = self.others_state, self.others_yaw_rate
        x, y, _, h = self.ego_state
        if len(others):
            # Followers (behind the ego's rear, heading its way) are theirs to avoid, not the ego's.
            c, s = math.cos(h), math.sin(h)
            behind = (others[:, 0] - x) * c + (others[:, 1] - y) * s < -0.5 * self.ego_size[0]
            same_way = np.cos(others[:, 3] - h) > 0.5
            keep = ~(behind & same_way)
            others, rates = others[keep], rates[keep]
        k = int(self.config["planner_obstacles"])
        if len(others) > k:
            d = np.hypot(others[:, 0] - x, others[:, 1] - y)
            nearest = np.argsort(d, kind="stable")[:k]
            others, rates = others[nearest], rates[nearest]
        return Scene(ego=self.ego_state, path=self.path, obstacles=others, yaw_rates=rates,
                     left_bound=self.route.left_bound, right_bound=self.route.right_bound)

    def _simulate(self, action: int | None = None) -> None:
        if action is not None:
            self.action_type.act(action)
        index = self.action_type.selected
        # a change of controller by the coordinator (the first choice of an episode is none)
        self.switched = self._last_choice is not None and index != self._last_choice
        if self.config["ego_driver"] == "cilqr":
            self._last_choice = index
        world = self._world
        c = self.config
        dt = 1.0 / c["simulation_frequency"]
        rows = []
        for _ in range(self.frames_per_step):
            if c["ego_driver"] == "cilqr":  # with the SUMO driver, the control is read back after the step
                out = (self.plans or world.bank).act(index, self._scene())
                if not out.ok:
                    self.failure = f"controller failure: {out.failure}"
                    break
                control = out.action
                self.ego_state = bicycle_step(self.ego_state, control, world.bank.vehicle, dt)
            self.frame += 1
            try:
                if self.frame <= self.traffic.tracks.last_frame:
                    if c["agents"] == "replay":
                        self._exclude_entering(self.frame)
                    self.traffic.apply(self.frame)
                if c["ego_driver"] != "sumo":
                    self._mirror_ego(world.session)
                world.session.step()
            except Exception as exc:  # libsumo's TraCIException, a closed or dead SUMO, the session's own errors
                raise SimulationError(f"SUMO failed at frame {self.frame} of {self.recording.name} "
                                      f"(scenario {c['scenario']}): {exc}") from exc
            if c["ego_driver"] == "sumo":
                prev_v = self.ego_state[2]
                if not self._read_sumo_ego():
                    self.completed = True
                control = np.array([(self.ego_state[2] - prev_v) / dt, 0.0])
            self._read_others()
            if c["agents"] == "replay":
                self._release_followers()
            self.elapsed += dt
            rows.append(self._check_step(control))
            if self.crashed or self.offroad or self.completed:
                break
            if len(rows) < self.frames_per_step:  # the step's last frame is the env.render() after it
                self._automatic_rendering()
        self.enable_auto_render = False
        self.substeps = {k: np.array([r[i] for r in rows]) for i, k in enumerate(SUBSTEP_KEYS)}
        self.steps += self.frames_per_step
        self._sync_road()

    def _read_sumo_ego(self) -> bool:
        session = self._world.session
        if EGO_ID not in session.vehicle_ids():
            return False
        xf, yf, angle, v = session.poses([EGO_ID])[0]
        h = float(sumo_angle_to_psi(angle))
        x, y = front_to_centre(xf, yf, angle, self.ego_size[0])
        self.ego_state = np.array([float(x), float(y), float(v), h])
        return True

    def _check_step(self, control: np.ndarray) -> tuple[float, ...]:
        x, y, v, h = self.ego_state
        length, width = self.ego_size
        box = np.array([x, y, h, length, width])
        others = self.others_state
        ttc = math.inf
        if len(others):
            hit, ttc = ego_contact(box, float(v), others, TTC_HORIZON_S, TTC_RESOLUTION_S)
            self.crashed = self.crashed or hit
            ttc = float(ttc)
        s, lateral = self.route.project(self.ego_state[:2], s_hint=self.s_progress)
        self.s_progress = max(self.s_progress, s)
        self.lateral = lateral
        if abs(lateral) > self.config["offroad_distance"]:
            self.offroad = True
        if self.s_progress >= self.route.length - self.config["completion_distance"]:
            self.completed = True
        accel = float(control[0])
        return (self.elapsed, x, y, v, h, accel, float(control[1]), ttc)

    # -- reward, termination, info ------------------------------------------------------------------------

    def _progress_fraction(self) -> float:
        span = max(self.route.length - self.config["completion_distance"] - self.s_start, 1e-6)
        return float(min(max((self.s_progress - self.s_start) / span, 0.0), 1.0))

    def _rewards(self, action: int | None) -> dict[str, float]:
        w = self.config["reward"]
        new_progress = self._progress_fraction()
        rewards = {
            "progress": w["progress"] * (new_progress - self.progress),
            "completion": w["completion"] * float(self.completed and not self.crashed),
            "collision": w["collision"] * float(self.crashed),
            "failure": w["failure"] * float(self.failure is not None and not self.crashed),
            "offroad": w["offroad"] * float(self.offroad and not self.crashed),
            "switch": w["switch"] * float(self.switched),
        }
        self.progress = new_progress
        return rewards

    def _reward(self, action: int | None) -> float:
        self.last_rewards = self._rewards(action)
        return float(sum(self.last_rewards.values()))

    def _is_terminated(self) -> bool:
        return bool(self.crashed or self.completed or self.offroad or self.failure is not None)

    def _is_truncated(self) -> bool:
        return bool(self.time >= self.config["duration"] and not self._is_terminated())

    def _end_reason(self) -> str | None:
        if self.crashed:
            return "collision"
        if self.failure is not None:
            return self.failure
        if self.offroad:
            return "left the road"
        if self.completed:
            return None
        if self.time >= self.config["duration"]:
            return "time limit"
        return None

    def _info(self, obs: Any, action: int | None = None) -> dict:
        world = self._world
        index = self.action_type.selected
        return {
            "speed": float(self.ego_state[2]),
            "crashed": bool(self.crashed),
            "completed": bool(self.completed and not self.crashed),
            "is_success": bool(self.completed and not self.crashed),  # what SB3's success_rate reads
            "progress": float(self.progress),
            "controller": int(index),
            "controller_name": world.bank.names[index] if self.config["ego_driver"] == "cilqr" else "sumo",
            "action": None if action is None else int(np.asarray(action).reshape(())),
            "failure": self._end_reason(),
            "rewards": dict(self.last_rewards),
            "substeps": {k: v.copy() for k, v in self.substeps.items()},
            "task": self.task,
            "route": self.route_index,
            "recording": self.recording.name,
            "start_frame": self.start_frame,
            "frame": self.frame,
            "ego": self.ego_state.copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        self.last_rewards = {k: 0.0 for k in _REWARD_KEYS}
        info["rewards"] = dict(self.last_rewards)
        info["action"] = None
        return obs, info

    # -- highway-env road and rendering -------------------------------------------------------------------

    def _build_road(self) -> None:
        road = Road(network=self._world.road_network, np_random=self.np_random, record_history=False)
        ego = Vehicle(None, self.ego_state[:2].copy(), float(self.ego_state[3]), float(self.ego_state[2]))
        ego.road = road
        ego.color = VehicleGraphics.GREEN
        ego.LENGTH, ego.WIDTH = self.ego_size
        road.vehicles.append(ego)
        self.road = road
        self.vehicle = ego
        self._road_vehicles: dict[str, Vehicle] = {}
        self._sync_road()

    def _sync_road(self) -> None:
        road = self.road
        ego = self.vehicle
        ego.position = self.ego_state[:2].copy()
        ego.heading = float(self.ego_state[3])
        ego.speed = float(self.ego_state[2])
        ego.crashed = bool(self.crashed)
        current = dict(zip(self.others_ids, self.others_state))
        for vid in [v for v in self._road_vehicles if v not in current]:
            road.vehicles.remove(self._road_vehicles.pop(vid))
        for vid, (x, y, v, h, length, width) in current.items():
            veh = self._road_vehicles.get(vid)
            if veh is None:
                veh = Vehicle(None, np.array([x, y]), float(h), float(v))
                veh.road = road
                veh.color = VehicleGraphics.BLUE
                veh.LENGTH, veh.WIDTH = float(length), float(width)
                veh.diagonal = math.hypot(veh.LENGTH, veh.WIDTH)
                self._road_vehicles[vid] = veh
                road.vehicles.append(veh)
            veh.position = np.array([x, y])
            veh.heading = float(h)
            veh.speed = float(v)

    def update_metadata(self, video_real_time_ratio: int = 1) -> None:
        """``render_fps`` for real-time videos: the coordinator's step rate, or the simulation's where highway-env's
        video hook (``set_record_video_wrapper``) records every sub-step (highway-env's own default plays them
        twice as fast). Set on this env only: highway-env's writes into the class's shared dict."""
        c = self.config
        rate = c["simulation_frequency"] if self._record_video_wrapper else c["policy_frequency"]
        self.metadata = {**type(self).metadata, "render_fps": video_real_time_ratio * rate}

    def _automatic_rendering(self) -> None:
        """A sub-step's frame, for highway-env's video hook: the highway-env vehicles follow SUMO first."""
        if self.viewer is not None and self.enable_auto_render:
            self._sync_road()
            super()._automatic_rendering()

    def render(self) -> np.ndarray | None:
        # Frames are drawn off screen; without a display, SDL would probe for one (Wayland) and complain on stderr.
        if self.render_mode == "rgb_array" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
        frame = super().render()
        if frame is not None:
            return np.ascontiguousarray(frame[::-1])
        return None

    def close(self) -> None:
        super().close()
        self._close_world()
