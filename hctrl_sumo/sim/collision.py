"""Collision and time-to-collision between oriented boxes (the recorded length and width of each vehicle), by the
box geometry of :mod:`hctrl_sumo.vehicle.boxes`; compiled with numba: it runs at every 0.1 s step.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hctrl_sumo.vehicle.boxes import overlap, overlaps

__all__ = ["ego_contact", "overlaps", "time_to_collision"]


@numba.njit(cache=True)
def time_to_collision(
    box: np.ndarray, velocity: np.ndarray, others: np.ndarray, other_velocities: np.ndarray,
    horizon: float = 5.0, dt: float = 0.1,
) -> float:
    """Earliest time (s) at which ``box`` and any of ``others`` overlap when all keep their velocity.

    :param box: (5,) the ego's box; :param velocity: (2,) its velocity (m/s, x and y).
    :param others: (M, 5) boxes; :param other_velocities: (M, 2).
    :param horizon: how far ahead to look (s, default 5); ``inf`` when no overlap within it.
    :param dt: time resolution (s, default 0.1).
    """
    steps = int(round(horizon / dt))
    a = box.copy()
    b = np.empty(5)
    best = np.inf
    for j in range(others.shape[0]):
        # the centres' distance is linear in t: where its least value over the time still open exceeds the boxes'
        # circumradii (with a margin far above rounding), no step can overlap and the pair is skipped
        px = box[0] - others[j, 0]
        py = box[1] - others[j, 1]
        wx = velocity[0] - other_velocities[j, 0]
        wy = velocity[1] - other_velocities[j, 1]
        w2 = wx * wx + wy * wy
        t_end = min(steps * dt, best)
        t_min = 0.0 if w2 == 0.0 else min(max(-(px * wx + py * wy) / w2, 0.0), t_end)
        reach = 0.5 * (math.hypot(box[3], box[4]) + math.hypot(others[j, 3], others[j, 4]))
        if math.hypot(px + wx * t_min, py + wy * t_min) > reach * (1.0 + 1e-9) + 1e-6:
            continue
        for k in range(steps + 1):
            t = k * dt
            if t >= best:
                break
            a[0] = box[0] + velocity[0] * t
            a[1] = box[1] + velocity[1] * t
            for m in range(5):
                b[m] = others[j, m]
            b[0] += other_velocities[j, 0] * t
            b[1] += other_velocities[j, 1] * t
            if overlap(a, b):
                best = t
                break
    return best


@numba.njit(cache=True)
def ego_contact(box: np.ndarray, speed: float, vehicles: np.ndarray, horizon: float = 5.0,
                dt: float = 0.1) -> tuple[bool, float]:
    """Whether ``box`` (5,), moving at ``speed`` (m/s) along its heading, overlaps any of ``vehicles`` now, and its
    :func:`time_to_collision` with them, in one compiled call.

    :param vehicles: (M, 6) x, y, v, heading, length, width of each other vehicle's centre, each moving at its
        speed along its heading.
    """
    m = vehicles.shape[0]
    boxes = np.empty((m, 5))
    velocities = np.empty((m, 2))
    hit = False
    for j in range(m):
        boxes[j, 0] = vehicles[j, 0]
        boxes[j, 1] = vehicles[j, 1]
        boxes[j, 2] = vehicles[j, 3]
        boxes[j, 3] = vehicles[j, 4]
        boxes[j, 4] = vehicles[j, 5]
        velocities[j, 0] = vehicles[j, 2] * math.cos(vehicles[j, 3])
        velocities[j, 1] = vehicles[j, 2] * math.sin(vehicles[j, 3])
        if not hit and overlap(box, boxes[j]):
            hit = True
    velocity = np.array([speed * math.cos(box[2]), speed * math.sin(box[2])])
    return hit, time_to_collision(box, velocity, boxes, velocities, horizon, dt)
