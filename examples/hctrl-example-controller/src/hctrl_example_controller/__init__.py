"""GapKeeper: a controller of its own for the hctrl-sumo bank, registered by entry point as ``gap-keeper``.

It drives along the route's centreline (pure pursuit) at the speed that keeps ``time_gap`` seconds to the nearest
vehicle ahead in its lane, never above its reference speed, braking at ``brake`` m/s^2 at most. A plan is this rule
rolled out over the bank's horizon, the others predicted at constant velocity.
"""

from __future__ import annotations

import numpy as np

from hctrl_sumo.planning.controller import BaseController
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.planning.tracking import pursuit_steer
from hctrl_sumo.vehicle.bicycle import step


class GapKeeper(BaseController):
    """Keeps a time gap to the vehicle ahead.

    :param time_gap: the gap kept [s]. :param lane_width: how far from the centreline a vehicle counts as ahead [m].
    :param gain: how fast the speed error is closed [1/s]. :param brake: the hardest braking it uses [m/s^2].
    """

    def __init__(self, time_gap: float = 2.0, lane_width: float = 3.0, gain: float = 1.0, brake: float = 4.0):
        if time_gap <= 0 or lane_width <= 0 or gain <= 0 or brake <= 0:
            raise ValueError("time_gap, lane_width, gain and brake must be positive")
        self.time_gap, self.lane_width, self.gain, self.brake = time_gap, lane_width, gain, brake

    def _target_speed(self, ego: np.ndarray, others: np.ndarray) -> float:
        v_ref = self.setup.v_ref or 0.0
        if not len(others):
            return v_ref
        c, s = np.cos(ego[3]), np.sin(ego[3])
        dx, dy = others[:, 0] - ego[0], others[:, 1] - ego[1]
        ahead, side = c * dx + s * dy, -s * dx + c * dy
        gaps = ahead[(ahead > 0) & (np.abs(side) < 0.5 * self.lane_width)] - self.setup.vehicle.length
        return v_ref if not len(gaps) else float(np.clip(gaps.min() / self.time_gap, 0.0, v_ref))

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        setup, car = self.setup, self.setup.vehicle
        plan = np.empty((setup.horizon + 1, 4))
        controls = np.empty((setup.horizon, 2))
        plan[0] = scene.ego
        obstacles = scene.obstacles
        for k in range(setup.horizon):
            others = obstacles[:, :2] + k * setup.dt * obstacles[:, 2:3] * np.column_stack(
                [np.cos(obstacles[:, 3]), np.sin(obstacles[:, 3])])
            target = self._target_speed(plan[k], others)
            accel = float(np.clip(self.gain * (target - plan[k, 2]), -self.brake, car.accel_max))
            steer = pursuit_steer(scene.path.xy, scene.path.s, plan[k], car.wheelbase, car.lr, car.steer_max,
                                  1.0, 4.0)[0]
            controls[k] = (accel, steer)
            plan[k + 1] = step(plan[k], controls[k], car, setup.dt)
        failure = self.first_step_failure(scene, plan)
        return ControlOutput(controls[0].copy(), failure is None, failure, plan, 0.0, controls)
