"""The coordinator environment's config: a tree of frozen dataclasses, loaded and checked by :mod:`hctrl_sumo.spec`
like the run, scenario and bank specs.

The env takes it as a highway-env config dict (``CoordinatorEnv(config={...})``, ``gymnasium.make(id,
config=...)``) or from a TOML file of the same keys (``--env-config``, :func:`load_env_config`); either way
:func:`env_config` checks it and names the key (and the file) of anything wrong. A partial table (``[reward]``
with only ``switch``) keeps the other keys of that table. Units are in the field docs.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hctrl_sumo.errors import ConfigError
from hctrl_sumo.spec import from_dict, read_toml

TASK_NAMES = ("left", "right", "straight", "uturn")
COORDINATOR = "Coordinator"
"""The ``observation.type`` of the coordinator's own observation; any other highway-env type replaces the table."""
SET_BY_COMMAND = ("scenario", "dataset_dir", "split", "fold", "agents", "ego_driver")
"""Env config keys an ``--env-config`` file may not set: the command's own options and policies set them."""


@dataclass(frozen=True)
class ObservationConfig:
    """The coordinator's observation (:class:`~hctrl_sumo.envs.observation.CoordinatorObservation`)."""

    type: str = field(default=COORDINATOR, metadata={"doc": "Coordinator, or a highway-env observation type"})
    vehicles_count: int = field(default=8, metadata={"positive": True, "doc": "k nearest vehicles observed"})
    perception_distance: float = field(default=50.0, metadata={
        "positive": True, "doc": "farther vehicles are unseen [m]"})
    position_scale: float = field(default=50.0, metadata={"positive": True, "doc": "one unit of observed x, y [m]"})
    speed_scale: float = field(default=10.0, metadata={"positive": True, "doc": "one unit of observed speed [m/s]"})
    goals: tuple[str, ...] = field(default=("left", "right", "straight"),
                                   metadata={"choices": TASK_NAMES, "doc": "the goal one-hot's order"})
    controller: bool = field(default=False, metadata={"doc": "append the driving controller's one-hot"})
    route_frame: bool = field(default=False, metadata={"doc": "append the lateral offset and heading to the route"})
    time: bool = field(default=False, metadata={"doc": "append the elapsed share of the duration"})
    plans: bool = field(default=False, metadata={"doc": "append the features of every controller's plan"})


@dataclass(frozen=True)
class ActionConfig:
    """The coordinator's action: the index of a controller of the bank."""

    type: str = field(default="ControllerBank", metadata={
        "choices": ("ControllerBank",), "doc": "one discrete action per controller of the bank"})
    mask: str = field(default="none", metadata={
        "choices": ("none", "failure", "plan"),
        "doc": "which controllers action_masks() and info['action_mask'] rule out (envs/plans.py's MASKS)"})


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights: ``progress`` is paid for the whole route; ``time`` for each second the step took; the rest
    once, where it happens."""

    progress: float = field(default=10.0, metadata={"doc": "for the whole route (start to completion)"})
    completion: float = field(default=5.0, metadata={"doc": "bonus on completing the route"})
    collision: float = field(default=-20.0, metadata={"doc": "on a collision"})
    failure: float = field(default=-20.0, metadata={"doc": "on a controller failure"})
    offroad: float = field(default=-20.0, metadata={"doc": "on leaving the road"})
    switch: float = field(default=0.0, metadata={"doc": "each change of controller (0: the paper's reward)"})
    time: float = field(default=0.0, metadata={
        "max": 0.0, "doc": "per second driven, a price on time (<= 0; 0: the paper's reward)"})


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the ego's start perturbation."""

    lateral_std: float = field(default=0.2, metadata={
        "non_negative": True, "doc": "lateral offset, clipped to +-0.4 m [m]"})
    longitudinal_std: float = field(default=1.0, metadata={
        "non_negative": True, "doc": "along the route, folded forward [m]"})
    heading_std: float = field(default=0.03, metadata={"non_negative": True, "doc": "heading [rad]"})
    speed_std: float = field(default=0.5, metadata={"non_negative": True, "doc": "start speed [m/s]"})


@dataclass(frozen=True)
class EnvConfig:
    """Everything the coordinator environment is configured by (highway-env's display keys included)."""

    scenario: str = field(default="roundabout", metadata={"doc": "bundled name or a scenario of dataset_dir"})
    dataset_dir: str | None = field(default=None, metadata={"doc": "INTERACTION folder; none: the bundled data"})
    split: str = field(default="train", metadata={"choices": ("train", "test"), "doc": "recordings"})
    fold: int | None = field(default=None, metadata={
        "non_negative": True, "doc": "leave-one-recording-out: this track-file number is the test split"})
    agents: str = field(default="replay", metadata={"choices": ("replay", "reactive"), "doc": "recorded traffic"})
    controllers: str = field(default="cilqr9", metadata={"doc": "controller-bank spec (path or bundled name)"})
    ego_driver: str = field(default="cilqr", metadata={
        "choices": ("cilqr", "sumo"), "doc": "the chosen controller drives, or SUMO's driver (action ignored)"})
    simulation_frequency: float = field(default=10.0, metadata={
        "positive": True, "doc": "simulation steps a second [Hz]"})
    policy_frequency: float = field(default=1.0, metadata={
        "positive": True, "doc": "coordinator choices a second [Hz]"})
    duration: float = field(default=50.0, metadata={"positive": True, "doc": "the episode's time limit [s]"})
    tasks: tuple[str, ...] = field(default=("left", "right", "straight"),
                                   metadata={"choices": TASK_NAMES, "non_empty": True, "doc": "tasks to draw"})
    observation: ObservationConfig = ObservationConfig()
    action: ActionConfig = ActionConfig()
    reward: RewardConfig = RewardConfig()
    ego_noise: NoiseConfig = NoiseConfig()
    planner_obstacles: int = field(default=8, metadata={"positive": True, "doc": "nearest vehicles a controller sees"})
    offroad_distance: float = field(default=3.0, metadata={
        "positive": True, "doc": "off the road this far from the route centreline [m]"})
    completion_distance: float = field(default=2.0, metadata={
        "positive": True, "doc": "completed this far before the route's end [m]"})
    reactive_followers: bool = field(default=True, metadata={
        "doc": "in replay, a recorded car closing in on the ego from behind is handed to SUMO's car-following"})
    start_clearance: float = field(default=1.0, metadata={
        "non_negative": True, "doc": "clearance kept round the ego's start box [m]"})
    start_clearance_s: float = field(default=3.0, metadata={
        "non_negative": True, "doc": "how long the start is kept clear [s]"})
    default_start_speed: float = field(default=5.0, metadata={
        "non_negative": True, "doc": "start speed where no recorded car entered on the route [m/s]"})
    sumo_seed: int = field(default=0, metadata={"non_negative": True, "doc": "added to each episode's --seed for SUMO, drawn from the episode's seed"})
    other_vehicles_type: str = field(default="highway_env.vehicle.behavior.IDMVehicle", metadata={
        "doc": "highway-env class of the vehicles synchronised from SUMO for its observations and viewer"})
    screen_width: int = field(default=600, metadata={"positive": True, "doc": "rendered frame width [px]"})
    screen_height: int = field(default=600, metadata={"positive": True, "doc": "rendered frame height [px]"})
    centering_position: tuple[float, float] = field(default=(0.5, 0.5), metadata={
        "doc": "where the ego sits in the frame, as fractions of its width and height"})
    scaling: float = field(default=3.0, metadata={"positive": True, "doc": "rendering scale [px/m]"})
    show_trajectories: bool = field(default=False, metadata={"doc": "highway-env viewer: draw past positions"})
    render_agent: bool = field(default=True, metadata={"doc": "highway-env viewer: draw the ego"})
    offscreen_rendering: bool | None = field(default=None, metadata={
        "doc": "highway-env viewer: render without a window (unset: as highway-env decides)"})
    manual_control: bool = field(default=False, metadata={"doc": "highway-env viewer: steer from the keyboard"})
    real_time_rendering: bool = field(default=False, metadata={"doc": "highway-env viewer: pace frames in real time"})
    neighbour_vehicles_connected_lanes: bool = field(default=False, metadata={
        "doc": "highway-env: neighbours searched on connected lanes too"})

    def __post_init__(self) -> None:
        if self.simulation_frequency % self.policy_frequency:
            raise ValueError("'simulation_frequency' must be a multiple of 'policy_frequency'")


def _merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` over ``base``: a partial table keeps the other keys of its table, except an observation of
    another type than the coordinator's, which replaces the table."""
    merged = dict(base)
    for key, value in overrides.items():
        old = merged.get(key)
        keeps = isinstance(old, Mapping) and isinstance(value, Mapping)
        if key == "observation" and keeps and value.get("type", COORDINATOR) != COORDINATOR:
            keeps = False
        merged[key] = {**old, **value} if keeps else value
    return merged


def env_config(overrides: Mapping[str, Any] | None = None, base: Mapping[str, Any] | None = None,
               where: str = "config") -> tuple[EnvConfig, dict[str, Any] | None]:
    """The checked config of ``overrides`` over ``base`` (the defaults when None), and the table of a highway-env
    observation type when one replaces the coordinator's (else None).

    :param overrides: config keys to set. :param base: a full config dict (e.g. the env's current one).
    :param where: what names the config in messages (a file's path and ``config``).
    :raises ConfigError: an unknown key, a value of the wrong type or out of range, naming ``where`` and the key.
    """
    data = _merge(dict(base) if base is not None else as_dict(EnvConfig()), overrides or {})
    for key in ("dataset_dir", "controllers"):
        if isinstance(data.get(key), os.PathLike):
            data[key] = os.fspath(data[key])
    observation = data.get("observation")
    other = None
    if isinstance(observation, Mapping) and observation.get("type", COORDINATOR) != COORDINATOR:
        other, data = dict(observation), {k: v for k, v in data.items() if k != "observation"}
    return from_dict(EnvConfig, data, where, ConfigError), other


def as_dict(config: EnvConfig, observation: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The highway-env config dict of ``config`` (tables as dicts, arrays as lists); ``observation`` replaces its
    observation table (a highway-env type's)."""
    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return list(v) if isinstance(v, tuple) else v
    out = {k: plain(v) for k, v in dataclasses.asdict(config).items()}
    if observation is not None:
        out["observation"] = dict(observation)
    return out


def load_env_config(path: str | Path) -> dict[str, Any]:
    """Env config overrides from a TOML file (``hctrl train|evaluate --env-config``), checked as the env checks
    its config: e.g. ``duration = 40.0`` or a table ``[observation]`` with ``controller = true``.

    :raises ConfigError: a missing or malformed file, an unknown key or a bad value, or a key in
        :data:`SET_BY_COMMAND`; the message names the file.
    """
    data = read_toml(path, ConfigError)
    for key in SET_BY_COMMAND:
        if key in data:
            raise ConfigError(f"{path}: '{key}' is set by the command's options, not by an env config file")
    env_config(data, where=f"{path}: config")
    return data
