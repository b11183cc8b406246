"""An episode's start, drawn from the scenario, a recording and a random generator, and nothing else.

A recording of the requested split, a start frame in the scenario's window for that recording, a task among the
configured ones that the map offers, one of that task's routes, and the ego at the route's entry at the map's
edge with Gaussian noise on position, heading and speed. The start speed is the median speed of the recorded
vehicles entering on that route's entry lanelet in that recording, and no more than the speed of the recorded
vehicle ahead of the ego in its lane, if one is within :data:`LEADER_RANGE_M`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hctrl_sumo.dataset.tracks import Tracks
from hctrl_sumo.envs.config import NoiseConfig
from hctrl_sumo.envs.world import World
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.maps.routes import start_pose

MAX_START_LATERAL_M = 0.4
"""The start's lateral noise is clipped to this (m), so the ego starts inside its lane."""
LEADER_RANGE_M = 40.0
"""The ego starts no faster than a recorded vehicle this close ahead of it in its lane (m)."""
LANE_HALF_WIDTH_M = 2.5
"""A recorded vehicle this close (m) sideways of the ego's heading line is in its lane."""


@dataclass(frozen=True)
class EpisodeStart:
    """Where an episode starts.

    :param recording: the recording replayed. :param start_frame: its first frame.
    :param task: ``left``, ``right``, ``straight`` or ``uturn``. :param route_index: the ego's route (of the map's).
    :param ego: (4,) x, y [m], speed [m/s], heading [rad] of the ego's centre.
    """

    recording: Path
    start_frame: int
    task: str
    route_index: int
    ego: np.ndarray


def draw_recording(world: World, split: str, rng: np.random.Generator) -> Path:
    """One recording of ``split``, uniformly (the first draw of an episode).

    :raises ScenarioError: the scenario has no recording for ``split``.
    """
    recordings = world.scenario.recordings(split)
    return Path(recordings[int(rng.integers(len(recordings)))])


def episode_start(world: World, recording: Path, rng: np.random.Generator, *, split: str, tasks: tuple[str, ...],
                  horizon_frames: int, noise: NoiseConfig, default_speed: float) -> EpisodeStart:
    """The start of an episode on ``recording``: frame, task, route and noisy ego pose and speed (in that order of
    draws from ``rng``).

    :param world: the scenario's world (map routes, recordings).
    :param recording: the recording (from :func:`draw_recording`).
    :param rng: the episode's generator.
    :param split: the split ``recording`` is of (its start window depends on it).
    :param tasks: tasks to draw from; those the map offers are kept.
    :param horizon_frames: frames of the episode's time limit (the start leaves that many in the recording).
    :param noise: the perturbation of the start pose and speed.
    :param default_speed: the start speed where no recorded vehicle entered on the route (m/s).
    :raises ConfigError: the map has no route for any of ``tasks``.
    """
    tracks = world.tracks(recording)
    lo, hi = world.scenario.start_window(tracks, horizon_frames, split)
    start_frame = int(rng.integers(lo, hi + 1))
    available = [t for t in tasks if any(r.task == t for r in world.routes)]
    if not available:
        raise ConfigError(f"config: the map of scenario '{world.name}' has no route for tasks {list(tasks)}")
    task = available[int(rng.integers(len(available)))]
    candidates = [i for i, r in enumerate(world.routes) if r.task == task]
    route_index = candidates[int(rng.integers(len(candidates)))]
    route = world.routes[route_index]

    x0, y0, h0 = start_pose(route)
    lateral = float(np.clip(rng.normal(0.0, noise.lateral_std), -MAX_START_LATERAL_M, MAX_START_LATERAL_M))
    longitudinal = abs(float(rng.normal(0.0, noise.longitudinal_std)))
    x0 += longitudinal * math.cos(h0) - lateral * math.sin(h0)
    y0 += longitudinal * math.sin(h0) + lateral * math.cos(h0)
    h0 += float(rng.normal(0.0, noise.heading_std))
    v0 = max(0.0, world.entry_speed(recording, route, default_speed) + float(rng.normal(0.0, noise.speed_std)))
    v0 = min(v0, leader_speed(tracks, start_frame, x0, y0, h0))
    return EpisodeStart(recording=recording, start_frame=start_frame, task=task, route_index=route_index,
                        ego=np.array([x0, y0, v0, h0]))


def leader_speed(tracks: Tracks, frame: int, x: float, y: float, h: float) -> float:
    """The speed of the nearest recorded vehicle ahead in the lane of a pose at ``frame`` (``inf`` if none within
    :data:`LEADER_RANGE_M`): the ego enters no faster than the car it follows, as the traffic does."""
    fr = tracks.frame(frame)
    if len(fr) == 0:
        return math.inf
    c, s = math.cos(h), math.sin(h)
    lon = (fr.x - x) * c + (fr.y - y) * s
    lat = -(fr.x - x) * s + (fr.y - y) * c
    ahead = (lon > 0) & (lon < LEADER_RANGE_M) & (np.abs(lat) < LANE_HALF_WIDTH_M) & (np.cos(fr.psi_rad - h) > 0.5)
    return float(fr.speed[ahead][np.argmin(lon[ahead])]) if ahead.any() else math.inf
