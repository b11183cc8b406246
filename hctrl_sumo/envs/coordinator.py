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

The rooms it leaves the work to: :mod:`~hctrl_sumo.envs.world` (a scenario's fixed parts),
:mod:`~hctrl_sumo.envs.start` (where an episode starts), :mod:`~hctrl_sumo.envs.traffic` (the recorded traffic
around the ego), :mod:`~hctrl_sumo.envs.driver` (who drives the ego) and :mod:`~hctrl_sumo.envs.episode` (the
episode's state, its checks and reward, read by the observation and the info).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.observation import observation_factory
from highway_env.road.road import Road
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle

from hctrl_sumo.envs.action import ControllerAction
from hctrl_sumo.envs.config import COORDINATOR, EnvConfig, as_dict, env_config
from hctrl_sumo.envs.driver import EGO_ID, EGO_ROUTE, EgoDriver, make_driver
from hctrl_sumo.envs.episode import SUBSTEP_KEYS, EpisodeState
from hctrl_sumo.envs.observation import CoordinatorObservation
from hctrl_sumo.envs.plans import BankPlans, feasible
from hctrl_sumo.envs.start import draw_recording, episode_start
from hctrl_sumo.envs.traffic import TrafficAroundEgo, clearance_box, start_clearance
from hctrl_sumo.envs.world import World, load_world, world_key
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.maps.routes import TaskRoute
from hctrl_sumo.planning.bank import ControllerBank
from hctrl_sumo.sim.session import SUMO_SEED_LIMIT


class CoordinatorEnv(AbstractEnv):
    """H-CtRL's coordinator POMDP over SUMO; see the module docstring and :meth:`default_config`."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 1}
    """``render_fps``: frames per second of simulated time, so that recorded videos play at real time (one frame
    per coordinator step; with highway-env's ``set_record_video_wrapper``, one per 0.1 s sub-step)."""

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self._world: World | None = None
        self.episode: EpisodeState | None = None
        """The episode now running (None before the first reset)."""
        self.traffic: TrafficAroundEgo | None = None
        self.driver: EgoDriver | None = None
        self.plans: BankPlans | None = None
        """Every controller's plan from the current state, for the observation's ``plans`` and the action mask
        (None without either)."""
        super().__init__(config, render_mode)
        self.update_metadata()  # before a RecordVideo wrapper reads it

    # -- configuration ------------------------------------------------------------------------------------

    @classmethod
    def default_config(cls) -> dict:
        """The defaults of :class:`~hctrl_sumo.envs.config.EnvConfig` (its fields say what each key does), as
        highway-env's config dict."""
        return as_dict(EnvConfig())

    def configure(self, config: dict | None) -> None:
        """Set ``config``'s keys over the current config (a partial table keeps its other keys), checked.

        :raises ConfigError: an unknown key or a bad value, named.
        """
        self.settings, observation = env_config(config, base=self.config)
        self.config = as_dict(self.settings, observation)
        super().configure(None)

    # -- the world ----------------------------------------------------------------------------------------

    def _ensure_world(self) -> World:
        c = self.settings
        key = world_key(c.scenario, c.dataset_dir, c.fold, c.controllers)
        if self._world is not None and self._world.key == key:
            return self._world
        self._close_world()
        self._world = load_world(c.scenario, c.dataset_dir, c.fold, c.controllers,
                                 step_length=1.0 / c.simulation_frequency)
        return self._world

    def _close_world(self) -> None:
        if self._world is not None:
            self._world.close()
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
        self.action_type = ControllerAction(self)
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # -- episodes ---------------------------------------------------------------------------------------

    def _reset(self) -> None:
        world = self._ensure_world()
        c = self.settings
        rng = self.np_random
        freq = c.simulation_frequency
        self.frames_per_step = int(freq // c.policy_frequency)
        recording = draw_recording(world, c.split, rng)
        start = episode_start(world, recording, rng, split=c.split, tasks=c.tasks,
                              horizon_frames=int(round(c.duration * freq)), noise=c.ego_noise,
                              default_speed=c.default_start_speed)
        vehicle = world.bank.vehicle
        episode = EpisodeState(
            recording=recording, start_frame=start.start_frame, frame=start.start_frame, task=start.task,
            route_index=start.route_index, route=world.routes[start.route_index],
            path=world.paths[start.route_index], ego=start.ego,
            ego_size=(float(vehicle.length), float(vehicle.width)))
        box = clearance_box(episode.ego, episode.ego_size, c.start_clearance)
        excluded = start_clearance(world.tracks(recording), episode.start_frame, box,
                                   int(round(c.start_clearance_s * freq)))
        session = world.session
        session.close()
        # SUMO's own randomness (driver imperfection) differs between episodes and repeats with the episode's seed;
        # drawn last, so the episode's other draws do not move
        session.seed = (c.sumo_seed + int(rng.integers(SUMO_SEED_LIMIT))) % SUMO_SEED_LIMIT
        session.begin = (episode.start_frame - 1) / freq
        session.start()
        self.traffic = TrafficAroundEgo(
            world, recording, episode.start_frame, c.agents, excluded, c.start_clearance,
            release_followers=c.reactive_followers,
            yaw_rates=world.bank.spec.solver.predictor == "constant_turn", dt=1.0 / freq)
        observed = self.config["observation"].get("type") == COORDINATOR and c.observation.plans
        wants_plans = observed or c.action.mask != "none"
        self.plans = BankPlans(world.bank) if wants_plans and c.ego_driver == "cilqr" else None
        self.driver = make_driver(c.ego_driver, world.bank, c.planner_obstacles, self.plans)
        edges = world.route_edges[episode.route_index]
        session.add_route(EGO_ROUTE, edges)
        self.driver.add(session, episode, edges)
        self.traffic.start(episode.frame)
        session.step()
        episode.others_ids, episode.others, episode.others_yaw_rate = self.traffic.observe(episode.frame, EGO_ID)
        world.bank.reset()
        episode.locate()
        self.episode = episode
        self._build_road()
        self._plan()

    def _plan(self) -> None:
        """Every controller plans from the state reached, for the observation and the action mask."""
        if self.plans is not None:
            self.plans.plan(self.driver.scene(self.episode))

    def action_masks(self) -> np.ndarray:
        """The controllers ``[action] mask`` leaves to choose from now (sb3-contrib's ``action_masks()``
        convention; :func:`~hctrl_sumo.envs.plans.feasible`): every one where the mask is ``none``."""
        if self.plans is None:
            return np.ones(len(self.bank), dtype=bool)
        return feasible(self.plans.features, self.settings.action.mask)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        info["action"] = None
        return obs, info

    def step(self, action: int | np.integer | np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One coordinator step: the chosen controller drives for ``simulation_frequency / policy_frequency``
        sub-steps (fewer when the episode ends in between)."""
        self._simulate(action)
        obs = self.observation_type.observe()
        reward = self._reward(action)
        terminated, truncated = self._is_terminated(), self._is_truncated()
        info = self._info(obs, action)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _simulate(self, action: int | np.integer | np.ndarray | None = None) -> None:
        if action is not None:
            self.action_type.act(action)
        index = self.action_type.selected
        episode, driver, traffic = self.episode, self.driver, self.traffic
        # a change of controller by the coordinator (the first choice of an episode is none)
        episode.switched = episode.choice is not None and index != episode.choice
        if driver.chooses:
            episode.choice = index
        c = self.settings
        session = self._world.session
        dt = 1.0 / c.simulation_frequency
        rows = []
        for _ in range(self.frames_per_step):
            control = driver.act(index, episode, dt)
            if isinstance(control, str):
                episode.failure = f"controller failure: {control}"
                break
            episode.frame += 1
            try:
                traffic.apply(episode.frame, episode.ego, episode.ego_size)
                driver.sync(session, episode)
                session.step()
            except Exception as exc:  # libsumo's TraCIException, a closed or dead SUMO, the session's own errors
                raise SimulationError(f"SUMO failed at frame {episode.frame} of {episode.recording.name} "
                                      f"(scenario {c.scenario}): {exc}") from exc
            control, present = driver.read(session, episode, control, dt)
            if not present:  # SUMO's driver took the ego to its route's end
                episode.completed = True
            episode.others_ids, episode.others, episode.others_yaw_rate = traffic.observe(episode.frame, EGO_ID)
            traffic.hand_off_followers(episode.ego, episode.ego_size, episode.others_ids, episode.others)
            episode.time += dt
            rows.append(episode.check(control, c.offroad_distance, c.completion_distance))
            if episode.crashed or episode.offroad or episode.completed:
                break
            if len(rows) < self.frames_per_step:  # the step's last frame is the env.render() after it
                self._automatic_rendering()
        self.enable_auto_render = False
        episode.substeps = {k: np.array([r[i] for r in rows]) for i, k in enumerate(SUBSTEP_KEYS)}
        episode.decisions += 1
        self._sync_road()
        self._plan()

    def _reward(self, action: int | np.integer | np.ndarray | None) -> float:
        return float(sum(self.episode.pay(self.settings.reward, self.settings.completion_distance).values()))

    def _is_terminated(self) -> bool:
        return self.episode.terminated

    def _is_truncated(self) -> bool:
        return bool(self.episode.out_of_time(self.settings.duration) and not self.episode.terminated)

    def _info(self, obs: Any, action: int | np.integer | np.ndarray | None = None) -> dict:
        episode = self.episode
        index = self.action_type.selected
        return {
            "speed": float(episode.ego[2]),
            "crashed": bool(episode.crashed),
            "completed": bool(episode.completed and not episode.crashed),
            "is_success": bool(episode.completed and not episode.crashed),  # what SB3's success_rate reads
            "progress": float(episode.progress),
            "controller": int(index),
            "controller_name": self.driver.controller_name(index),
            "action": None if action is None else int(np.asarray(action).reshape(())),
            "end": episode.end(self.settings.duration),
            "rewards": dict(episode.rewards),
            "substeps": {k: v.copy() for k, v in episode.substeps.items()},
            "task": episode.task,
            "route": episode.route_index,
            "recording": episode.recording.name,
            "start_frame": episode.start_frame,
            "frame": episode.frame,
            "ego": episode.ego.copy(),
            "action_mask": self.action_masks(),
        }

    # -- highway-env road and rendering -------------------------------------------------------------------

    def _build_road(self) -> None:
        episode = self.episode
        road = Road(network=self._world.road_network, np_random=self.np_random, record_history=False)
        ego = Vehicle(None, episode.ego[:2].copy(), float(episode.ego[3]), float(episode.ego[2]))
        ego.road = road
        ego.color = VehicleGraphics.GREEN
        ego.LENGTH, ego.WIDTH = episode.ego_size
        road.vehicles.append(ego)
        self.road = road
        self.vehicle = ego
        self._road_vehicles: dict[str, Vehicle] = {}
        self._sync_road()

    def _sync_road(self) -> None:
        road, ego, episode = self.road, self.vehicle, self.episode
        ego.position = episode.ego[:2].copy()
        ego.heading = float(episode.ego[3])
        ego.speed = float(episode.ego[2])
        ego.crashed = bool(episode.crashed)
        current = dict(zip(episode.others_ids, episode.others))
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
