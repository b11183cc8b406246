"""The state of one episode, which the observation, the reward and the info read, and the checks of every
0.1 s sub-step (collision, time to collision, progress, leaving the road, completion)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hctrl_sumo.envs.config import RewardConfig
from hctrl_sumo.maps.routes import TaskRoute
from hctrl_sumo.planning.scene import ReferencePath
from hctrl_sumo.sim.collision import ego_contact

SUBSTEP_KEYS = ("t", "x", "y", "v", "psi", "accel", "steer", "ttc")
REWARD_KEYS = ("progress", "completion", "collision", "failure", "offroad", "switch", "time")
TTC_HORIZON_S = 5.0
"""Time-to-collision looks this far ahead (s); beyond it the TTC is ``inf``."""
TTC_RESOLUTION_S = 0.1
CLOCK_TOLERANCE_S = 1e-9
"""The clock sums 0.1 s sub-steps, which float addition leaves a few 1e-15 s short of the time limit."""


@dataclass
class EpisodeState:
    """One episode as it stands after its last sub-step.

    :param recording: the recording replayed. :param start_frame: its first frame. :param frame: the frame SUMO
        shows now.
    :param task: the ego's task. :param route_index: its route among the map's. :param route: that route.
    :param path: the route as the planners' reference path.
    :param ego: (4,) x, y [m], speed [m/s], heading [rad] of the ego's centre. :param ego_size: length, width (m).
    :param s_start: arc length of the ego's start along the route (m).
    :param s: the furthest arc length the ego has reached (m). :param lateral: its signed distance from the
        route's centreline now (m, positive to the left).
    :param progress: the route's progress paid so far (0 at the start, 1 at completion); updated once per
        coordinator step, when the reward is paid.
    :param time: the clock: seconds since the start (the sum of the sub-steps run).
    :param paid_time: the clock when the reward was last paid (s).
    :param decisions: coordinator steps taken. :param choice: the last controller the coordinator chose that
        drove (None before the first). :param switched: the last step changed controller.
    :param others_ids, others, others_yaw_rate: the other vehicles: SUMO ids, (M, 6) x, y, v, heading, length,
        width of their centres, yaw rates (rad/s).
    :param crashed, completed, offroad: how it ended, if it did. :param failure: a controller's failure.
    :param rewards: the terms of the last reward. :param substeps: the last step's sub-steps (:data:`SUBSTEP_KEYS`).
    """

    recording: Path
    start_frame: int
    frame: int
    task: str
    route_index: int
    route: TaskRoute
    path: ReferencePath
    ego: np.ndarray
    ego_size: tuple[float, float]
    s_start: float = 0.0
    s: float = 0.0
    lateral: float = 0.0
    progress: float = 0.0
    time: float = 0.0
    paid_time: float = 0.0
    decisions: int = 0
    choice: int | None = None
    switched: bool = False
    others_ids: list[str] = field(default_factory=list)
    others: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    others_yaw_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    crashed: bool = False
    completed: bool = False
    offroad: bool = False
    failure: str | None = None
    rewards: dict[str, float] = field(default_factory=lambda: {k: 0.0 for k in REWARD_KEYS})
    substeps: dict[str, np.ndarray] = field(default_factory=lambda: {k: np.zeros(0) for k in SUBSTEP_KEYS})

    def locate(self) -> None:
        """Project the ego onto its route: the start's arc length and lateral offset (at reset)."""
        self.s, self.lateral = self.route.project(self.ego[:2])
        self.s_start = self.s

    def check(self, control: np.ndarray, offroad_distance: float, completion_distance: float) -> tuple[float, ...]:
        """After a sub-step: collision, progress, leaving the road, completion; the sub-step's row
        (:data:`SUBSTEP_KEYS`).

        :param control: the acceleration and steering the ego drove with.
        :param offroad_distance: lateral distance from the centreline that is leaving the road (m).
        :param completion_distance: the route completes this close to its end (m).
        """
        x, y, v, h = self.ego
        box = np.array([x, y, h, *self.ego_size])
        others = self.others
        ttc = math.inf
        if len(others):
            hit, ttc = ego_contact(box, float(v), others, TTC_HORIZON_S, TTC_RESOLUTION_S)
            self.crashed = self.crashed or hit
            ttc = float(ttc)
        s, self.lateral = self.route.project(self.ego[:2], s_hint=self.s)
        self.s = max(self.s, s)
        if abs(self.lateral) > offroad_distance:
            self.offroad = True
        if self.s >= self.route.length - completion_distance:
            self.completed = True
        return (self.time, x, y, v, h, float(control[0]), float(control[1]), ttc)

    def pay(self, weights: RewardConfig, completion_distance: float) -> dict[str, float]:
        """The reward terms of the step just run (:data:`REWARD_KEYS`); ``progress`` is paid for the share of the
        route (start to completion) gained since the last step, ``time`` for the seconds since then (fewer than a
        step's where the episode ended part-way)."""
        span = max(self.route.length - completion_distance - self.s_start, 1e-6)
        progress = float(min(max((self.s - self.s_start) / span, 0.0), 1.0))
        self.rewards = {
            "progress": weights.progress * (progress - self.progress),
            "completion": weights.completion * float(self.completed and not self.crashed),
            "collision": weights.collision * float(self.crashed),
            "failure": weights.failure * float(self.failure is not None and not self.crashed),
            "offroad": weights.offroad * float(self.offroad and not self.crashed),
            "switch": weights.switch * float(self.switched),
            "time": weights.time * (self.time - self.paid_time),
        }
        self.progress, self.paid_time = progress, self.time
        return self.rewards

    @property
    def terminated(self) -> bool:
        """Ended by a collision, completion, leaving the road or a controller failure."""
        return bool(self.crashed or self.completed or self.offroad or self.failure is not None)

    def out_of_time(self, duration: float) -> bool:
        """The clock has reached the time limit ``duration`` (s)."""
        return self.time >= duration - CLOCK_TOLERANCE_S

    def end(self, duration: float) -> str | None:
        """Why the episode ended: ``collision``, the controller's failure, ``left the road``, ``time limit``, or
        None (completed, or not ended)."""
        if self.crashed:
            return "collision"
        if self.failure is not None:
            return self.failure
        if self.offroad:
            return "left the road"
        if self.completed:
            return None
        if self.out_of_time(duration):
            return "time limit"
        return None
