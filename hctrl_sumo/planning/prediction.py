"""Obstacle prediction over the plan's horizon.

The default, ``constant_velocity``, extrapolates each obstacle's current position along its current heading at
its current speed: it uses nothing but the present observation. ``oracle`` reads the future poses that the
caller put into :attr:`Scene.predicted`; it exists only for analysis and must be asked for by name.
"""

from __future__ import annotations

import numpy as np

from hctrl_sumo.planning.scene import ObservationError, Scene

PREDICTORS = ("constant_velocity", "oracle")


def constant_velocity(obstacles: np.ndarray, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, H+1, 2) [m] and headings (M, H+1) [rad] of obstacles (M, 6) at steps 0..H of ``dt`` [s]."""
    t = np.arange(horizon + 1) * dt
    vel = obstacles[:, 2:3] * np.stack([np.cos(obstacles[:, 3]), np.sin(obstacles[:, 3])], axis=-1)
    xy = obstacles[:, None, 0:2] + t[None, :, None] * vel[:, None, :]
    return xy, np.repeat(obstacles[:, 3:4], horizon + 1, axis=1)


def predict(scene: Scene, horizon: int, dt: float,
            predictor: str = "constant_velocity") -> tuple[np.ndarray, np.ndarray]:
    """Predicted obstacle centres (M, H+1, 2) and headings (M, H+1) by the named predictor."""
    if predictor == "constant_velocity":
        return constant_velocity(scene.obstacles, horizon, dt)
    if predictor == "oracle":
        if scene.predicted is None or scene.predicted.shape[1] < horizon + 1:
            raise ObservationError(f"predicted: the oracle predictor needs (M, >= {horizon + 1}, 3) future poses")
        future = scene.predicted[:, : horizon + 1]
        return np.ascontiguousarray(future[..., :2]), np.ascontiguousarray(future[..., 2])
    raise ValueError(f"unknown predictor {predictor!r} (expected one of: {', '.join(PREDICTORS)})")
