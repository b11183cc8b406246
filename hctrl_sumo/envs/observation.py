"""The coordinator's observation: the k nearest vehicles relative to the ego, plus ego speed, progress and goal.

A flat ``Box`` (float32) of ``k * 6 + 2 + len(goals)`` values, and the optional ego features after them:

- for each of the ``vehicles_count`` nearest vehicles within ``perception_distance`` (nearest first; absent
  rows are zeros): presence (1), x and y in the ego's frame (m / ``position_scale``), speed
  (m/s / ``speed_scale``), cos and sin of its heading relative to the ego's;
- the ego's speed (m/s / ``speed_scale``) and its progress along the route (0 at the entry, 1 at the exit);
- the goal one-hot, in the order of ``goals`` (default left, right, straight);
- with ``controller``: the one-hot of the controller driving now (n values; all zeros before the episode's
  first choice);
- with ``route_frame``: the ego's lateral offset from the route centreline (m / the env's ``offroad_distance``,
  so +-1 is leaving the road; positive to the left) and cos, sin of its heading relative to the centreline's;
- with ``time``: the episode's elapsed time as a fraction of its ``duration``;
- with ``plans``: for each controller of the bank, five numbers of the plan it makes from the current state
  (:mod:`~hctrl_sumo.envs.plans`: clearance to the obstacles, predicted time to collision, road-edge margin,
  first-step failure, progress over the horizon); zeros when SUMO's driver drives.

The paper's observation is the first three (the defaults). The ego features tell the coordinator what its last
choice is doing (a switch to a slower planner in the middle of a manoeuvre), where the ego is in its lane and
how much time is left.

Computed from numpy arrays the environment already holds, so it costs no pandas and no lane look-ups.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import ObservationType

from hctrl_sumo.envs.plans import PLAN_FEATURES

if TYPE_CHECKING:
    from hctrl_sumo.envs.coordinator import CoordinatorEnv

FEATURES = ("presence", "x", "y", "v", "cos_h", "sin_h")


def relative_features(ego: np.ndarray, others: np.ndarray, count: int, distance: float,
                      position_scale: float, speed_scale: float) -> np.ndarray:
    """The (count, 6) block of the nearest ``others`` (M, >=4: x, y, v, heading) seen from ``ego`` (x, y, v, heading)."""
    out = np.zeros((count, len(FEATURES)))
    if len(others) == 0:
        return out
    d = others[:, :2] - ego[:2]
    dist = np.hypot(d[:, 0], d[:, 1])
    order = np.argsort(dist, kind="stable")
    order = order[dist[order] <= distance][:count]
    if order.size == 0:
        return out
    c, s = np.cos(ego[3]), np.sin(ego[3])
    dx, dy = d[order, 0], d[order, 1]
    dh = others[order, 3] - ego[3]
    n = order.size
    out[:n, 0] = 1.0
    out[:n, 1] = (c * dx + s * dy) / position_scale
    out[:n, 2] = (-s * dx + c * dy) / position_scale
    out[:n, 3] = others[order, 2] / speed_scale
    out[:n, 4] = np.cos(dh)
    out[:n, 5] = np.sin(dh)
    return out


class CoordinatorObservation(ObservationType):
    """k nearest vehicles (x, y, v, heading relative to the ego, presence), ego speed, progress, goal one-hot.

    :param vehicles_count: k, the number of vehicles observed (default 8).
    :param perception_distance: vehicles farther than this (m, default 50) are not observed.
    :param position_scale: metres per unit of the x, y features (default 50).
    :param speed_scale: m/s per unit of the speed features (default 10).
    :param goals: the goal one-hot's order (default ``("left", "right", "straight")``).
    :param controller: append the one-hot of the controller driving now (default False).
    :param route_frame: append the ego's lateral offset and heading relative to the route (default False).
    :param time: append the elapsed fraction of the episode's duration (default False).
    :param plans: append the features of every controller's plan from the current state (default False).
    """

    def __init__(self, env: CoordinatorEnv, vehicles_count: int = 8, perception_distance: float = 50.0,
                 position_scale: float = 50.0, speed_scale: float = 10.0,
                 goals: tuple[str, ...] | list[str] = ("left", "right", "straight"), controller: bool = False,
                 route_frame: bool = False, time: bool = False, plans: bool = False, **kwargs: Any) -> None:
        super().__init__(env)
        self.vehicles_count = int(vehicles_count)
        self.perception_distance = float(perception_distance)
        self.position_scale = float(position_scale)
        self.speed_scale = float(speed_scale)
        self.goals = tuple(goals)
        self.controller = controller
        self.route_frame = route_frame
        self.time = time
        self.plans = plans

    def space(self) -> spaces.Box:
        n = self.vehicles_count * len(FEATURES) + 2 + len(self.goals)
        n += len(self.env.bank) * (self.controller + len(PLAN_FEATURES) * self.plans) + 3 * self.route_frame + self.time
        return spaces.Box(low=-np.inf, high=np.inf, shape=(n,), dtype=np.float32)

    def observe(self) -> np.ndarray:
        env = self.env
        episode = env.episode
        ego = episode.ego
        block = relative_features(ego, episode.others, self.vehicles_count, self.perception_distance,
                                  self.position_scale, self.speed_scale)
        goal = np.array([1.0 if episode.task == g else 0.0 for g in self.goals])
        # the progress paid up to the previous step: the reward for this one is paid after the observation
        parts = [block.ravel(), np.array([ego[2] / self.speed_scale, episode.progress]), goal]
        if self.controller:
            onehot = np.zeros(len(env.bank))
            if episode.decisions > 0:  # a controller has been chosen in this episode
                onehot[env.action_type.selected] = 1.0
            parts.append(onehot)
        if self.route_frame:
            dh = ego[3] - episode.route.point_at(episode.s)[2]
            parts.append(np.array([episode.lateral / env.settings.offroad_distance, np.cos(dh), np.sin(dh)]))
        if self.time:
            parts.append(np.array([episode.time / env.settings.duration]))
        if self.plans:
            driving = env.plans
            parts.append(driving.features.ravel() if driving is not None
                         else np.zeros(len(env.bank) * len(PLAN_FEATURES)))
        return np.concatenate(parts).astype(np.float32)
