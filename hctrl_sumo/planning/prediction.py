"""Obstacle prediction over the plan's horizon.

``constant_velocity`` extrapolates each obstacle's current position along its current heading at its current
speed. ``constant_turn`` also keeps each obstacle's current yaw rate (:attr:`Scene.yaw_rates`), so a car halfway
through a turn or circling a roundabout is predicted along its arc instead of straight off it, into the lanes
beside it; the yaw rate is clipped to :data:`MAX_YAW_RATE`, ignored below :data:`MIN_TURN_SPEED` (where
headings are mostly noise) and the heading change over the horizon is capped at :data:`MAX_TURN` (a turn ends).
Both use nothing but the present observation. ``oracle`` reads the future poses that the caller put into
:attr:`Scene.predicted`; it exists only for analysis and must be asked for by name.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hctrl_sumo.planning.scene import ObservationError, Scene

PREDICTORS = ("constant_velocity", "constant_turn", "oracle")

MAX_YAW_RATE = 0.8
"""Largest yaw rate kept by ``constant_turn`` [rad/s] (a car at 6 m/s on an 7.5 m radius)."""
MAX_TURN = 0.5 * math.pi
"""Largest heading change ``constant_turn`` predicts over the horizon [rad]."""
MIN_TURN_SPEED = 1.0
"""Below this speed [m/s] ``constant_turn`` predicts at constant heading."""


@numba.njit(cache=True)
def constant_velocity(obstacles: np.ndarray, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, H+1, 2) [m] and headings (M, H+1) [rad] of obstacles (M, 6) at steps 0..H of ``dt`` [s]."""
    m = obstacles.shape[0]
    xy = np.empty((m, horizon + 1, 2))
    heading = np.empty((m, horizon + 1))
    for j in range(m):
        vx = obstacles[j, 2] * math.cos(obstacles[j, 3])
        vy = obstacles[j, 2] * math.sin(obstacles[j, 3])
        for k in range(horizon + 1):
            t = k * dt
            xy[j, k, 0] = obstacles[j, 0] + t * vx
            xy[j, k, 1] = obstacles[j, 1] + t * vy
            heading[j, k] = obstacles[j, 3]
    return xy, heading


def constant_turn(obstacles: np.ndarray, yaw_rates: np.ndarray | None, horizon: int,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`constant_velocity`, each obstacle turning at its yaw rate (M,) [rad/s] (clipped, capped).

    Positions follow the exact arc of each step (the heading changes linearly within it); without yaw rates
    this is :func:`constant_velocity`.
    """
    m = len(obstacles)
    if yaw_rates is None or m == 0:
        return constant_velocity(obstacles, horizon, dt)
    v = obstacles[:, 2]
    w = np.where(v >= MIN_TURN_SPEED, np.clip(yaw_rates, -MAX_YAW_RATE, MAX_YAW_RATE), 0.0)
    t = np.arange(horizon + 1) * dt
    turn = np.clip(w[:, None] * t[None, :], -MAX_TURN, MAX_TURN)          # (M, H+1) heading change so far
    heading = obstacles[:, 3:4] + turn
    h0, h1 = heading[:, :-1], heading[:, 1:]
    dh = h1 - h0
    small = np.abs(dh) < 1e-9
    safe = np.where(small, 1.0, dh)
    # distance v*dt along an arc whose heading goes h0 -> h1: chord factors sin/cos integrals over dh
    fx = np.where(small, np.cos(h0), (np.sin(h1) - np.sin(h0)) / safe)
    fy = np.where(small, np.sin(h0), (np.cos(h0) - np.cos(h1)) / safe)
    step = (v * dt)[:, None]
    xy = np.empty((m, horizon + 1, 2))
    xy[:, 0] = obstacles[:, 0:2]
    xy[:, 1:, 0] = obstacles[:, 0:1] + np.cumsum(step * fx, axis=1)
    xy[:, 1:, 1] = obstacles[:, 1:2] + np.cumsum(step * fy, axis=1)
    return xy, heading


def predict(scene: Scene, horizon: int, dt: float,
            predictor: str = "constant_velocity") -> tuple[np.ndarray, np.ndarray]:
    """Predicted obstacle centres (M, H+1, 2) and headings (M, H+1) by the named predictor."""
    if predictor == "constant_velocity":
        return constant_velocity(scene.obstacles, horizon, dt)
    if predictor == "constant_turn":
        return constant_turn(scene.obstacles, scene.yaw_rates, horizon, dt)
    if predictor == "oracle":
        if scene.predicted is None or scene.predicted.shape[1] < horizon + 1:
            raise ObservationError(f"predicted: the oracle predictor needs (M, >= {horizon + 1}, 3) future poses")
        future = scene.predicted[:, : horizon + 1]
        return np.ascontiguousarray(future[..., :2]), np.ascontiguousarray(future[..., 2])
    raise ValueError(f"unknown predictor {predictor!r} (expected one of: {', '.join(PREDICTORS)})")
