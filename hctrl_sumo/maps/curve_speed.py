"""Curve speeds: the highest speed at which a lane's shape can be driven within a lateral acceleration.

A car on a curve of radius ``r`` at speed ``v`` feels ``v**2 / r`` sideways, so a lane whose tightest point has
radius ``r_min`` is driven at no more than ``sqrt(a_lat * r_min)``. SUMO's drivers follow lane speeds but do
not slow for curves themselves, so the converter writes each lane's and each connection's (internal lane's)
speed as the lower of the map's limit and this bound (:func:`curve_speed`).

The curvature at each vertex is the shape's mean curvature over the arc :data:`HALF_CHORD_M` before and after
it (heading change over arc length: the radius of the circular arc that turns as much over as long), headings
taken from chords a few metres long, so that neither the centimetre jitter of a drawn centreline nor a corner
between two drawn points reads as a bend tighter than a car would drive through it.
"""

from __future__ import annotations

import numpy as np

from hctrl_sumo.maps.sumo_geometry import arc_lengths, interpolate

LATERAL_ACCEL_M_S2 = 2.5
"""Lateral acceleration (m/s^2) that bounds curve speeds. Drivers in the real INTERACTION SR roundabout
recordings (000 and 002) keep 99 % of their moving time under 2.6 m/s^2 (95 % under 1.7) of lateral
acceleration (speed times yaw rate); netconvert's own turn-speed default, 5.5 m/s^2, lets SUMO's drivers take
the SR ring at 10 m/s where people drive 5-7 m/s."""

HALF_CHORD_M = 4.0
"""Arc length (m) before and after a vertex of the three points whose circle gives its curvature."""

MIN_HALF_CHORD_M = 0.5
"""A shape shorter than twice this (m) has no measurable curvature and is not bounded."""


def curvature(line: np.ndarray, half_chord: float = HALF_CHORD_M) -> np.ndarray:
    """Unsigned curvature (1/m) at each vertex of a polyline: the change of its heading over the arc from
    ``half_chord`` before the vertex to ``half_chord`` after it, divided by that arc's length.

    The heading at a point of the line is the direction of its chord from ``half_chord`` before the point to
    ``half_chord`` after it (cut at the line's ends, where the heading is the chord's middle's): exact on a
    circle, and centimetre jitter moves it by a fraction of a degree.

    :param line: the shape, ``(n, 2)`` metres.
    :param half_chord: half the arc (m); shortened to half the shape's length on a shorter shape, and a window
        that would leave the shape is slid inside it.
    :returns: ``(n,)`` curvatures; zeros for a shape shorter than ``2 * MIN_HALF_CHORD_M``.
    """
    line = np.asarray(line, dtype=np.float64)
    s = arc_lengths(line) if len(line) else np.zeros(0)
    total = float(s[-1]) if len(s) else 0.0
    h = min(float(half_chord), total / 2.0)
    if h < MIN_HALF_CHORD_M:
        return np.zeros(len(line))
    keep = np.concatenate(([True], np.diff(s) > 0))  # a repeated vertex would stall the interpolation
    pts, s = line[keep], s[keep]

    def tangent(at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chord directions near arc lengths ``at`` and the arc lengths of the chords' middles."""
        s0, s1 = np.clip(at - h, 0.0, total), np.clip(at + h, 0.0, total)
        d = interpolate(pts, s, s1) - interpolate(pts, s, s0)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12), 0.5 * (s0 + s1)

    mid = np.clip(arc_lengths(line), h, total - h)
    (t0, m0), (t1, m1) = tangent(mid - h), tangent(mid + h)
    turn = np.arctan2(np.abs(t0[:, 0] * t1[:, 1] - t0[:, 1] * t1[:, 0]), np.einsum("ij,ij->i", t0, t1))
    return turn / np.maximum(m1 - m0, 1e-9)


def curve_speed(line: np.ndarray, limit: float, lateral_accel: float = LATERAL_ACCEL_M_S2,
                half_chord: float = HALF_CHORD_M) -> float:
    """The speed (m/s) of a lane: the lower of ``limit`` and ``sqrt(lateral_accel * r)`` at its tightest vertex.

    :param line: the lane's shape, ``(n, 2)`` metres.
    :param limit: the map's speed limit of the lane (m/s), kept where it is lower.
    :param lateral_accel: the lateral acceleration (m/s^2) the bound allows (default :data:`LATERAL_ACCEL_M_S2`).
    :param half_chord: see :func:`curvature`.
    """
    k = curvature(line, half_chord)
    kmax = float(k.max()) if k.size else 0.0
    if kmax <= 0.0:
        return float(limit)
    return float(min(limit, np.sqrt(lateral_accel / kmax)))
