"""Physical ranges of the values of a track file, checked when one is read and before one is written.

The bounds hold every road user the INTERACTION dataset records, with room to spare, and refuse what can only be
a mistake in the file (a negative length, a heading of 1e308 rad, a car kilometres off its map): such a value
would otherwise reach the simulation as a NaN, or as a vehicle SUMO cannot place.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

PEDESTRIAN_TYPE = "pedestrian/bicycle"
"""INTERACTION's agent type of the pedestrian files (which record no length or width)."""
VEHICLE_SIZE_M = {"length": (0.3, 25.0), "width": (0.3, 6.0)}
"""Length and width (m, inclusive) of a row of any agent type other than :data:`PEDESTRIAN_TYPE`."""
PEDESTRIAN_SIZE_M = {"length": (0.1, 4.0), "width": (0.1, 4.0)}
"""Length and width (m, inclusive) of a :data:`PEDESTRIAN_TYPE` row of a vehicle file."""
MAX_SPEED_M_S = 70.0
"""Fastest speed (m/s, the norm of vx and vy; 252 km/h)."""
MAX_ABS_PSI_RAD = 8.0 * math.pi
"""Largest heading magnitude (four turns, room for unwrapped headings); within it a heading outside (-pi, pi]
is normalised into it, beyond it the value is refused."""
POSITION_MARGIN_M = 100.0
"""How far (m) outside the map's extent (the bounding box of its roads) a position may lie."""
MAX_ABS_POSITION_M = 1e7
"""Largest ``|x|`` or ``|y|`` (m) where the map is not known: a projected frame on Earth is no larger."""

Extent = tuple[float, float, float, float]
"""A map's bounding box in its projected x/y: (xmin, ymin, xmax, ymax), m."""


def normalise_angle(psi: np.ndarray) -> np.ndarray:
    """``psi`` (rad) wrapped into (-pi, pi]; values already inside are returned unchanged, bit for bit."""
    wrapped = math.pi - np.mod(math.pi - psi, 2.0 * math.pi)
    wrapped = np.where(wrapped <= -math.pi, wrapped + 2.0 * math.pi, wrapped)  # mod can round up to 2 pi
    return np.where((psi > -math.pi) & (psi <= math.pi), psi, wrapped)


def _first(bad: np.ndarray) -> int | None:
    rows = np.flatnonzero(bad)
    return int(rows[0]) if rows.size else None


def _metres(v: float) -> str:
    return f"{v:g}"


def out_of_range(
    cols: Mapping[str, np.ndarray], agent_type: np.ndarray, sized: bool = True, extent: Extent | None = None,
) -> tuple[int, str, str] | None:
    """The first value outside its physical range, in column order: ``(row, column, problem)``, or ``None``.

    :param cols: finite float columns ``x``, ``y``, ``vx``, ``vy``, ``psi_rad`` and, when ``sized``, ``length`` and
        ``width``, all of one length.
    :param agent_type: each row's agent type (it selects the size bounds).
    :param sized: whether ``psi_rad``, ``length`` and ``width`` were read from the file (a pedestrian file has
        none: they are derived, and not checked).
    :param extent: the map's bounding box; positions must lie within :data:`POSITION_MARGIN_M` of it. ``None``
        (the map unknown): within :data:`MAX_ABS_POSITION_M` of the origin.
    :returns: the problem names the value and its range.
    """
    for k, name in enumerate(("x", "y")):
        if extent is None:
            lo, hi, where = -MAX_ABS_POSITION_M, MAX_ABS_POSITION_M, "the largest projected frame"
        else:
            lo, hi = extent[k] - POSITION_MARGIN_M, extent[k + 2] + POSITION_MARGIN_M
            where = f"the map's extent {_metres(extent[k])} to {_metres(extent[k + 2])} m grown by {POSITION_MARGIN_M:g} m"
        i = _first((cols[name] < lo) | (cols[name] > hi))
        if i is not None:
            return i, name, f"{name} {float(cols[name][i])!r} m is outside {_metres(lo)} to {_metres(hi)} m ({where})"
    vx, vy = cols["vx"], cols["vy"]
    with np.errstate(over="ignore"):
        i = _first(np.hypot(vx, vy) > MAX_SPEED_M_S)
    if i is not None:
        column = "vx" if abs(vx[i]) >= abs(vy[i]) else "vy"
        return i, column, (f"speed of vx {float(vx[i])!r}, vy {float(vy[i])!r} is above {MAX_SPEED_M_S:g} m/s "
                           f"(speeds range from 0 to {MAX_SPEED_M_S:g} m/s)")
    if not sized:
        return None
    i = _first(np.abs(cols["psi_rad"]) > MAX_ABS_PSI_RAD)
    if i is not None:
        return i, "psi_rad", (f"psi_rad {float(cols['psi_rad'][i])!r} is outside -8 pi to 8 pi rad (headings within it "
                              f"are normalised to (-pi, pi])")
    pedestrian = agent_type == PEDESTRIAN_TYPE
    for name in ("length", "width"):
        lo = np.where(pedestrian, PEDESTRIAN_SIZE_M[name][0], VEHICLE_SIZE_M[name][0])
        hi = np.where(pedestrian, PEDESTRIAN_SIZE_M[name][1], VEHICLE_SIZE_M[name][1])
        i = _first((cols[name] < lo) | (cols[name] > hi))
        if i is not None:
            return i, name, (f"{name} {float(cols[name][i])!r} m is outside {lo[i]:g} to {hi[i]:g} m "
                             f"(the range for agent type {str(agent_type[i])!r})")
    return None
