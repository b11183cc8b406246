"""SUMO's own driver model as a bank member: ``kind = "sumo"``.

When the coordinator chooses it, SUMO's car-following and junction model (the ``sumo`` baseline's driver) decides
the ego's speed for that coordinator step, on the ego's own vehicle in SUMO; the ego follows its route's
centreline at that speed (pure pursuit, as the IDM member), so that its pose and speed stay continuous when SUMO
takes over and when it hands back (the environment's driver does the driving, :mod:`hctrl_sumo.envs.driver`).

What it plans, for the observation's plan features and the action mask, is only what can be known before SUMO's
step: the route at the current speed. It fails, as every member, when that plan's first step breaks a physical
constraint.
"""

from __future__ import annotations

import numpy as np

from hctrl_sumo.planning.controller import BaseController, MemberSetup
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.planning.tracking import car_array, pursue, pursuit_steer

LOOKAHEAD_TIME = 1.0
"""Pure-pursuit look-ahead [s of travel] of the ego while SUMO sets its speed."""
LOOKAHEAD_MIN = 4.0
"""Its smallest look-ahead [m]."""


class SumoMember(BaseController):
    """The member whose steps SUMO's driver drives (see the module docstring)."""

    drives_in_sumo = True
    """Read by the environment's driver: this member's control comes from SUMO, after SUMO's step."""

    def initialize(self, setup: MemberSetup) -> None:
        super().initialize(setup)
        self._car = car_array(setup.vehicle)

    def steer(self, state: np.ndarray, scene: Scene) -> float:
        """The front steering [rad] that keeps the ego on its route's centreline."""
        vehicle = self.setup.vehicle
        return float(pursuit_steer(scene.path.xy, scene.path.s, np.asarray(state, dtype=np.float64),
                                   vehicle.wheelbase, vehicle.lr, vehicle.steer_max, LOOKAHEAD_TIME, LOOKAHEAD_MIN)[0])

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        """The route at the current speed over the horizon (what SUMO will do is known only after its step)."""
        setup = self.setup
        plan, controls = pursue(scene.ego, scene.path.xy, scene.path.s, self._car, LOOKAHEAD_TIME, LOOKAHEAD_MIN,
                                setup.dt, setup.horizon)
        failure = self.first_step_failure(scene, plan)
        return ControlOutput(controls[0].copy(), failure is None, failure, plan, 0.0, controls, 0)
