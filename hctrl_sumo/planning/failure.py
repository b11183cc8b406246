"""The bank's judgement of a plan that is not CILQR's: whether its first step breaks a physical constraint.

The same rule as CILQR's (:func:`hctrl_sumo.planning.cilqr.first_step_failure`): the ego's body at the plan's
step 1 overlapping an obstacle's body predicted for that step (oriented boxes, :mod:`hctrl_sumo.vehicle.boxes`),
or the side of one of the ego's two covering circles beyond a road edge.
"""

from __future__ import annotations

import numpy as np

from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.problem import ego_circles, polyline_signed_distance
from hctrl_sumo.planning.scene import Scene
from hctrl_sumo.vehicle.bicycle import VehicleParams
from hctrl_sumo.vehicle.boxes import overlaps

EDGE_TOLERANCE = 1e-6
"""A first-step road-edge value beyond this counts as broken [m] (as CILQR's)."""


def first_step_failure(scene: Scene, plan: np.ndarray, vehicle: VehicleParams, dt: float,
                       predictor: str = "constant_velocity") -> str | None:
    """Why ``plan`` (H+1, 4) breaks a physical constraint at its first step, or None.

    :param scene: what the plan was made in. :param vehicle: the ego. :param dt: the plan's step [s].
    :param predictor: how the obstacles are predicted to that step (the bank's ``solver.predictor``).
    """
    x, y, _, h = plan[1]
    if len(scene.obstacles):
        xy, heading = predict(scene, 1, dt, predictor)
        boxes = np.column_stack([xy[:, 1], heading[:, 1], scene.obstacles[:, 4:6]])
        if overlaps(np.array([x, y, h, vehicle.length, vehicle.width]), boxes).any():
            return "infeasible: obstacle at first step"
    circles = ego_circles(plan[1:2], vehicle.circle_offset).reshape(-1, 2)
    for bound, side in ((scene.left_bound, -1.0), (scene.right_bound, 1.0)):
        if bound is not None and len(bound) >= 2:
            if (polyline_signed_distance(circles, bound, side) - 0.5 * vehicle.width).min() < -EDGE_TOLERANCE:
                return "infeasible: road edge at first step"
    return None
