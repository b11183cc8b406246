"""Drivers calibrated on a recording: each recorded vehicle's desired speed, acceleration and deceleration.

SUMO's default driver wants to drive at the lane's speed and accelerates at 2.6 m/s^2; the people of a
recording do neither. :func:`calibrate_drivers` gives each track of a recording the parameters of a SUMO
vehicle type from what it did itself:

- desired speed (``maxSpeed``): the :data:`FREE_SPEED_PERCENTILE` th percentile of its speed over the frames
  in which it drove freely, with no vehicle within :data:`HEADWAY_S` (plus :data:`STANDSTILL_GAP_M`) ahead of
  it in its direction of travel (:func:`free_flow`), or of all its speeds where that is higher;
- ``speedFactor``: the :data:`SPEED_FACTOR_PERCENTILE` th percentile of its speed over the speed of the lane it
  was on (:func:`lane_speeds`; SUMO's own model of a driver's wish, a multiple of the lane's speed, which the
  converter bounds on curves, :mod:`hctrl_sumo.maps.curve_speed`), so that SUMO drives it at ``min(maxSpeed, speedFactor * lane speed)``:
  its own speed on the straight and its own speed on the ring or through a turn;
- ``accel``: the :data:`ACCEL_PERCENTILE` th percentile of its recorded acceleration over the frames in which it
  sped up (faster than :data:`SPEEDING_UP_M_S2`), over the share of ``accel`` a dawdling Krauss driver reaches
  (:data:`KRAUSS_ACCEL_SHARE`); a track that never sped up from well below its top speed (:data:`START_SHARE`)
  gets at least the median of the tracks that did, ``decel`` the percentile of its braking (speeds smoothed over :data:`SMOOTHING_S`);

Each is clipped to :data:`LIMITS`. A track with less than :data:`MIN_FREE_S` of free driving, or shorter than
:data:`MIN_TRACK_S`, says too little about its driver: it gets the parameters of a vehicle drawn from the
recording's estimated ones (seeded, so the same recording gives the same drivers), its desired speed, speed
factor, acceleration and deceleration raised to what it was itself recorded doing (its top speed, its top speed
over the lane's, its own percentiles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from hctrl_sumo.dataset.tracks import FRAME_S, Tracks

HEADWAY_S = 3.0
"""Time headway (s) within which a vehicle ahead counts as constraining: a driver with no vehicle closer than
this (at its own speed) drives at the speed it wants."""
STANDSTILL_GAP_M = 10.0
"""Bumper-to-bumper gap (m) added to the headway distance, so that a slow vehicle's free frames still have room."""
AHEAD_HALF_ANGLE_RAD = np.radians(35.0)
"""Half-angle of the cone ahead that holds a vehicle's leader: wide enough for a leader 20 m ahead on a ring of
radius 15 m, narrow enough to leave out the next lane on a straight."""
MAX_HEADING_DIFF_RAD = np.radians(100.0)
"""A vehicle ahead that heads more than this away (oncoming traffic) does not constrain the follower."""
FREE_SPEED_PERCENTILE = 90.0
SPEED_FACTOR_PERCENTILE = 98.0
"""The speed factor is taken nearer the top than the desired speed: ``maxSpeed`` caps the straights anyway, and
a turn or a ring is often a small part of a track."""
ACCEL_PERCENTILE = 95.0
SPEEDING_UP_M_S2 = 0.3
"""Frames accelerating faster than this (m/s^2) are the ones a driver's ``accel`` is measured on."""
MIN_SPEEDING_UP_S = 1.0
KRAUSS_ACCEL_SHARE = 0.85
"""What Krauss with SUMO's default imperfection (sigma 0.5, which SUMO's drivers keep) reaches of its ``accel``,
measured as a track's acceleration is (:data:`ACCEL_PERCENTILE` th percentile while speeding up): 0.84-0.86 for
accel 1.5 and 2.4 m/s^2 from a standstill, three seeds each. A recording shows the acceleration its driver
reached, so ``accel`` is the measured one over this share: otherwise SUMO's drivers speed up 15 % slower than
they were recorded to."""
START_SHARE = 0.5
"""A track that sped up from below this share of its top speed (from a queue, a yield line, a turn) shows its
driver's acceleration; SR and FT drivers that did so accelerate at a median 1.6-1.8 m/s^2, those that only cruised
show 1.2-1.4, below what they would do from a stop."""
SUMO_ACCEL_M_S2 = 2.6
"""SUMO's default passenger-car acceleration, for a recording in which no vehicle ever sped up."""
SMOOTHING_S = 0.9
"""Window (s) of the moving average applied to speeds before they are differentiated into accelerations."""
MIN_FREE_S = 3.0
MIN_TRACK_S = 3.0

LIMITS: dict[str, tuple[float, float]] = {
    "maxSpeed": (2.0, 25.0),
    "speedFactor": (0.2, 2.0),
    "accel": (1.0, 3.5),
    "decel": (4.5, 7.5),
}
"""Range (SI units) each calibrated parameter is clipped to. Krauss accelerates at ``accel`` whenever it is
below its desired speed, so the recorded acceleration is the parameter itself; 1.0 m/s^2 keeps a driver recorded
only cruising able to get going after a stop, 3.5 m/s^2 is a brisk car. ``decel`` is the braking a driver plans
with (following, yielding at a junction), and a recording shows only how hard it braked when it had to: a lower
bound, so the calibrated value is raised to SUMO's default 4.5 m/s^2 (with the recorded braking of people, under
1 m/s^2 for most SR drivers, SUMO's drivers wait at junctions for gaps far larger than the recorded ones) and
kept under 7.5 m/s^2, below SUMO's emergency braking (9 m/s^2). The speed factor keeps the bounds of SUMO's
default speed-factor distribution (0.2-2.0)."""
LANE_MATCH_M = 2.5
"""A recorded point farther than this (m) from every lane in its direction has no lane speed to compare with."""


@dataclass(frozen=True)
class Driver:
    """One vehicle's calibrated SUMO type parameters.

    :param max_speed: desired speed (m/s). :param speed_factor: its speed over the lane's speed.
    :param accel: maximum acceleration (m/s^2). :param decel: comfortable deceleration (m/s^2).
    :param estimated: ``True`` when measured on the vehicle's own track, ``False`` when drawn from the recording.
    """

    max_speed: float
    speed_factor: float
    accel: float
    decel: float
    estimated: bool

    def params(self) -> dict[str, float]:
        """SUMO's names for the parameters (``maxSpeed``, ``speedFactor``, ``accel``, ``decel``)."""
        return {"maxSpeed": self.max_speed, "speedFactor": self.speed_factor, "accel": self.accel, "decel": self.decel}


def free_flow(tracks: Tracks) -> np.ndarray:
    """Whether each row of ``tracks`` is free driving: no other vehicle ahead within the headway distance.

    A vehicle ``j`` is ahead of ``i`` when it lies within :data:`AHEAD_HALF_ANGLE_RAD` of ``i``'s heading, heads
    within :data:`MAX_HEADING_DIFF_RAD` of it, and their bumper gap is under ``STANDSTILL_GAP_M + HEADWAY_S * v_i``.
    """
    t = tracks
    n = len(t)
    # Every ordered pair of rows of the same frame, at once: row i of a frame of c rows pairs with its c rows.
    order = np.argsort(t.frame_id, kind="stable")
    _, first, count = np.unique(t.frame_id[order], return_index=True, return_counts=True)
    group = np.repeat(np.arange(first.shape[0]), count)
    reps = count[group]
    i = np.repeat(order, reps)
    within = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
    j = order[np.repeat(first[group], reps) + within]
    dx, dy = t.x[j] - t.x[i], t.y[j] - t.y[i]
    c, s = np.cos(t.psi_rad[i]), np.sin(t.psi_rad[i])
    along, across = dx * c + dy * s, dy * c - dx * s
    gap = along - 0.5 * (t.length[i] + t.length[j])
    reach = STANDSTILL_GAP_M + HEADWAY_S * np.hypot(t.vx[i], t.vy[i])
    dpsi = np.abs((t.psi_rad[j] - t.psi_rad[i] + np.pi) % (2.0 * np.pi) - np.pi)
    ahead = ((along > 0) & (np.abs(across) < np.tan(AHEAD_HALF_ANGLE_RAD) * along) & (gap < reach)
             & (dpsi < MAX_HEADING_DIFF_RAD) & (i != j))
    free = np.ones(n, dtype=bool)
    free[i[ahead]] = False
    return free


def lane_speeds(net: Any, x: np.ndarray, y: np.ndarray, psi: np.ndarray, vclass: str = "passenger") -> np.ndarray:
    """The speed (m/s) of the nearest lane, junction-internal lanes included, whose direction is within 45 degrees
    of ``psi`` at each point (x, y); NaN where no lane is within :data:`LANE_MATCH_M`.

    :param net: a ``sumolib.net.Net`` read with its internal lanes.
    """
    a, d, speed = [], [], []
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            if lane.allows(vclass):
                shape = np.asarray(lane.getShape(), dtype=np.float64)[:, :2]
                a.append(shape[:-1])
                d.append(np.diff(shape, axis=0))
                speed.append(np.full(len(shape) - 1, lane.getSpeed()))
    if not a:
        return np.full(np.shape(x), np.nan)
    a0, dd, sp = np.concatenate(a), np.concatenate(d), np.concatenate(speed)
    len2 = np.maximum(np.einsum("ij,ij->i", dd, dd), 1e-12)
    heading = np.arctan2(dd[:, 1], dd[:, 0])
    # Only segments whose box, grown by the match distance, holds a point can be its match: a grid of such boxes
    # leaves each point a few candidates instead of every segment of the network.
    lo = np.minimum(a0, a0 + dd) - LANE_MATCH_M
    hi = np.maximum(a0, a0 + dd) + LANE_MATCH_M
    origin = lo.min(axis=0)
    first = np.floor((lo - origin) / _CELL_M).astype(np.int64)
    last = np.floor((hi - origin) / _CELL_M).astype(np.int64)
    shape = last.max(axis=0) + 1
    cells = [np.arange(f0, l0 + 1)[:, None] * shape[1] + np.arange(f1, l1 + 1)[None, :]
             for f0, f1, l0, l1 in zip(first[:, 0].tolist(), first[:, 1].tolist(), last[:, 0].tolist(),
                                       last[:, 1].tolist())]
    cell = np.concatenate([c.ravel() for c in cells])
    seg = np.repeat(np.arange(len(cells)), [c.size for c in cells])
    order = np.lexsort((seg, cell))  # by cell, each cell's segments in ascending order (argmin's tie-break)
    starts = np.searchsorted(cell[order], np.arange(int(shape[0] * shape[1]) + 1))
    px = np.ascontiguousarray(x, dtype=np.float64).ravel()
    py = np.ascontiguousarray(y, dtype=np.float64).ravel()
    ph = np.ascontiguousarray(psi, dtype=np.float64).ravel()
    out = _nearest_speeds(px, py, ph, a0, dd, len2, heading, sp, seg[order], starts, origin, shape, _CELL_M,
                          LANE_MATCH_M)
    return out.reshape(np.shape(x))


_CELL_M = 10.0
"""Side (m) of the grid cells :func:`lane_speeds` sorts the lane segments into."""


@numba.njit(cache=True)
def _nearest_speeds(x, y, psi, a0, dd, len2, heading, sp, items, starts, origin, shape, cell_m, reach):
    out = np.full(x.shape[0], np.nan)
    for p in range(x.shape[0]):
        c0 = int(math.floor((x[p] - origin[0]) / cell_m))
        c1 = int(math.floor((y[p] - origin[1]) / cell_m))
        if c0 < 0 or c1 < 0 or c0 >= shape[0] or c1 >= shape[1]:
            continue
        c = c0 * shape[1] + c1
        best = np.inf
        speed = np.nan
        for n in range(starts[c], starts[c + 1]):
            i = items[n]
            if abs((psi[p] - heading[i] + math.pi) % (2.0 * math.pi) - math.pi) > math.pi / 4:
                continue
            rx = x[p] - a0[i, 0]
            ry = y[p] - a0[i, 1]
            t = min(max((rx * dd[i, 0] + ry * dd[i, 1]) / len2[i], 0.0), 1.0)
            dist = math.hypot(rx - t * dd[i, 0], ry - t * dd[i, 1])
            if dist < best:
                best = dist
                speed = sp[i]
        if best <= reach:
            out[p] = speed
    return out


def _smooth(values: np.ndarray, frames: int) -> np.ndarray:
    if values.shape[0] < frames or frames < 2:
        return values
    padded = np.pad(values, (frames // 2, frames - 1 - frames // 2), mode="edge")
    return np.convolve(padded, np.ones(frames) / frames, mode="valid")


def _acceleration(speed: np.ndarray, window: int) -> np.ndarray:
    """Acceleration (m/s^2) of a speed series, smoothed over ``window`` frames first."""
    return np.gradient(_smooth(speed, window), FRAME_S) if speed.shape[0] > 1 else np.zeros(1)


def _started(speed: np.ndarray, acc: np.ndarray) -> bool:
    """Whether a track sped up from below :data:`START_SHARE` of its top speed for :data:`MIN_SPEEDING_UP_S`."""
    return bool(((acc > SPEEDING_UP_M_S2) & (speed < START_SHARE * speed.max())).sum() * FRAME_S >= MIN_SPEEDING_UP_S)


def _clip(name: str, value: float) -> float:
    lo, hi = LIMITS[name]
    return float(np.clip(value, lo, hi))


def calibrate_drivers(tracks: Tracks, net: Any, seed: int = 0) -> dict[int, Driver]:
    """The calibrated driver of every track of a recording (rules in the module docstring).

    :param tracks: the recording (vehicle tracks).
    :param net: its network, a ``sumolib.net.Net`` read with its internal lanes (the lane speeds).
    :param seed: seeds the draw for tracks too short to estimate.
    :returns: track id -> :class:`Driver`.
    """
    speed = np.hypot(tracks.vx, tracks.vy)
    free = free_flow(tracks)
    moving = speed > 1.0
    ratio = np.full(len(tracks), np.nan)
    ratio[moving] = speed[moving] / lane_speeds(net, tracks.x[moving], tracks.y[moving], tracks.psi_rad[moving])
    window = max(int(round(SMOOTHING_S / FRAME_S)), 1)
    acc = {tid: _acceleration(speed[tracks.track_rows(tid)], window) for tid in tracks.track_ids.tolist()}
    # Krauss accelerates at ``accel`` (less its dawdling) whenever it is slower than it wants: the recorded
    # acceleration while the vehicle sped up. Only a start from well below its top speed shows what a driver
    # accelerates at; a track that only cruised shows the little it needed, so it gets at least the typical start.
    ups = {tid: float(np.percentile(a[a > SPEEDING_UP_M_S2], ACCEL_PERCENTILE)) / KRAUSS_ACCEL_SHARE
           for tid, a in acc.items() if (a > SPEEDING_UP_M_S2).sum() * FRAME_S >= MIN_SPEEDING_UP_S}
    started = {tid for tid in ups if _started(speed[tracks.track_rows(tid)], acc[tid])}
    floor = float(np.median([ups[tid] for tid in started])) if started else 0.0
    typical = floor or (float(np.median(list(ups.values()))) if ups else SUMO_ACCEL_M_S2)
    ups = {tid: up if tid in started else max(up, floor) for tid, up in ups.items()}
    own: dict[int, tuple[float, float, float, float]] = {}
    out: dict[int, Driver] = {}
    for tid in tracks.track_ids.tolist():
        s = tracks.track_rows(tid)
        v = speed[s]
        up = ups.get(tid, typical)
        down = float(np.percentile(np.maximum(-acc[tid], 0.0), ACCEL_PERCENTILE))
        r, f = ratio[s], free[s]
        own[tid] = (float(v.max()), float(np.nanmax(r)) if np.isfinite(r).any() else 0.0, up, down)
        r_free = r[f & np.isfinite(r)]
        if r_free.shape[0] * FRAME_S < MIN_FREE_S or v.shape[0] * FRAME_S < MIN_TRACK_S:
            continue
        # Nobody drives faster than they want: a high percentile over all its frames bounds its wish from below
        # where its "free" frames were not free (a queue whose head's leader has left the recorded area).
        vfree = max(np.percentile(v[f], FREE_SPEED_PERCENTILE), np.percentile(v, FREE_SPEED_PERCENTILE))
        factor = max(np.percentile(r_free, SPEED_FACTOR_PERCENTILE), np.nanpercentile(r, SPEED_FACTOR_PERCENTILE))
        out[tid] = Driver(_clip("maxSpeed", vfree), _clip("speedFactor", factor), _clip("accel", up),
                          _clip("decel", down), True)
    pool = [out[t] for t in sorted(out)]
    rng = np.random.default_rng(seed)
    for tid in sorted(set(own) - set(out)):
        vmax, rmax, up, down = own[tid]
        like = pool[int(rng.integers(len(pool)))] if pool else Driver(vmax, 1.0, up, down, False)
        out[tid] = Driver(_clip("maxSpeed", max(like.max_speed, vmax)),
                          _clip("speedFactor", max(like.speed_factor, rmax)),
                          _clip("accel", max(like.accel, up)), _clip("decel", max(like.decel, down)), False)
    return out
