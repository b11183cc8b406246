"""Pure conversions between INTERACTION poses and SUMO's vehicle reference.

INTERACTION gives a vehicle's centre and its heading ``psi`` (rad, counter-clockwise from the x axis).
SUMO places a vehicle by the middle of its front bumper and gives its angle in degrees clockwise from
north (the y axis), in [0, 360). All functions take scalars or numpy arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def psi_to_sumo_angle(psi_rad: ArrayLike) -> np.ndarray:
    """SUMO angle (deg, clockwise from north, in [0, 360)) of a heading ``psi_rad`` (rad, CCW from x)."""
    return np.mod(90.0 - np.degrees(psi_rad), 360.0)


def sumo_angle_to_psi(angle_deg: ArrayLike) -> np.ndarray:
    """Heading (rad, CCW from x, in (-pi, pi]) of a SUMO angle ``angle_deg`` (deg, clockwise from north)."""
    psi = np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64))
    return np.arctan2(np.sin(psi), np.cos(psi))


def centre_to_front(x: ArrayLike, y: ArrayLike, psi_rad: ArrayLike, length: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Middle of the front bumper of a vehicle of ``length`` (m) with centre (x, y) (m) and heading ``psi_rad``."""
    half = 0.5 * np.asarray(length, dtype=np.float64)
    return np.asarray(x) + half * np.cos(psi_rad), np.asarray(y) + half * np.sin(psi_rad)


def front_to_centre(
    x_front: ArrayLike, y_front: ArrayLike, angle_deg: ArrayLike, length: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Centre of a vehicle of ``length`` (m) whose front bumper is at (x_front, y_front) with SUMO angle ``angle_deg``."""
    rad = np.radians(angle_deg)
    half = 0.5 * np.asarray(length, dtype=np.float64)
    # Clockwise from north: the heading unit vector is (sin a, cos a).
    return np.asarray(x_front) - half * np.sin(rad), np.asarray(y_front) - half * np.cos(rad)
