"""Oriented boxes: whether the bodies of two vehicles overlap (the recorded length and width of each).

Boxes are rows ``(x, y, heading, length, width)`` with (x, y) the box centre and heading in radians,
counter-clockwise from the x axis. Separating-axis test, compiled with numba: it runs at every 0.1 s step. Below
both the simulator, which judges collisions by it, and the planners, which judge a plan's first step by it, so
that every controller fails by the same geometry as the episode does.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _corners(x: float, y: float, h: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(h), math.sin(h)
    hl, hw = 0.5 * length, 0.5 * width
    out = np.empty((4, 2))
    for i, (a, b) in enumerate(((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))):
        out[i, 0] = x + a * c - b * s
        out[i, 1] = y + a * s + b * c
    return out


@numba.njit(cache=True)
def _separated_on(axes_h: float, ca: np.ndarray, cb: np.ndarray) -> bool:
    for k in range(2):
        ax = math.cos(axes_h + k * 0.5 * math.pi)
        ay = math.sin(axes_h + k * 0.5 * math.pi)
        amin, amax, bmin, bmax = np.inf, -np.inf, np.inf, -np.inf
        for i in range(4):
            pa = ca[i, 0] * ax + ca[i, 1] * ay
            pb = cb[i, 0] * ax + cb[i, 1] * ay
            amin, amax = min(amin, pa), max(amax, pa)
            bmin, bmax = min(bmin, pb), max(bmax, pb)
        if amax < bmin or bmax < amin:
            return True
    return False


@numba.njit(cache=True)
def overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether boxes ``a`` and ``b`` (5,) overlap."""
    dx, dy = a[0] - b[0], a[1] - b[1]
    reach = 0.5 * (math.hypot(a[3], a[4]) + math.hypot(b[3], b[4]))
    if dx * dx + dy * dy > reach * reach:
        return False
    ca = _corners(a[0], a[1], a[2], a[3], a[4])
    cb = _corners(b[0], b[1], b[2], b[3], b[4])
    return not (_separated_on(a[2], ca, cb) or _separated_on(b[2], ca, cb))


@numba.njit(cache=True)
def overlaps(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Which of ``others`` (M, 5) overlap ``box`` (5,): a boolean array (M,)."""
    out = np.zeros(others.shape[0], dtype=np.bool_)
    for j in range(others.shape[0]):
        out[j] = overlap(box, others[j])
    return out
