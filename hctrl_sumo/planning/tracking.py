"""Compiled path tracking and IDM roll-outs on a route's centreline (numba: they run at every 0.1 s step, for every
member that plans).

The centreline is a polyline ``xy`` (N, 2) with arc length ``s`` (N,), its end segments extended. Steering is pure
pursuit from the rear axle; the car moves by the kinematic bicycle with its limits (:mod:`hctrl_sumo.vehicle`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hctrl_sumo.vehicle.bicycle import VehicleParams, _limited_step


@numba.njit(cache=True)
def _nearest(xy: np.ndarray, px: float, py: float, lo: int, hi: int) -> tuple[float, int, float]:
    """The squared distance, segment and its parameter of the point of segments ``lo..hi-1`` nearest (px, py)."""
    n = xy.shape[0] - 1
    best, bi, bt = np.inf, lo, 0.0
    for i in range(lo, hi):
        dx, dy = xy[i + 1, 0] - xy[i, 0], xy[i + 1, 1] - xy[i, 1]
        t = ((px - xy[i, 0]) * dx + (py - xy[i, 1]) * dy) / (dx * dx + dy * dy)
        if i > 0:
            t = max(t, 0.0)
        if i < n - 1:
            t = min(t, 1.0)
        ex, ey = px - xy[i, 0] - t * dx, py - xy[i, 1] - t * dy
        d2 = ex * ex + ey * ey
        if d2 < best:
            best, bi, bt = d2, i, t
    return best, bi, bt


@numba.njit(cache=True)
def _on_segment(xy: np.ndarray, s: np.ndarray, px: float, py: float, i: int, t: float) -> tuple[float, float, float]:
    dx, dy = xy[i + 1, 0] - xy[i, 0], xy[i + 1, 1] - xy[i, 1]
    seg = math.sqrt(dx * dx + dy * dy)
    lateral = (dx * (py - xy[i, 1]) - dy * (px - xy[i, 0])) / seg
    return s[i] + t * seg, lateral, math.atan2(dy, dx)


@numba.njit(cache=True)
def project(xy: np.ndarray, s: np.ndarray, px: float, py: float) -> tuple[float, float, float]:
    """Arc length [m], signed lateral offset [m] (positive left) and direction [rad] of the centreline at the
    point nearest (px, py)."""
    _, i, t = _nearest(xy, px, py, 0, xy.shape[0] - 1)
    return _on_segment(xy, s, px, py, i, t)


@numba.njit(cache=True)
def point_at(xy: np.ndarray, s: np.ndarray, at: float) -> tuple[float, float]:
    """The centreline's point at arc length ``at`` [m]."""
    i = min(max(np.searchsorted(s, at, side="right") - 1, 0), len(s) - 2)
    t = (at - s[i]) / (s[i + 1] - s[i])
    return xy[i, 0] + t * (xy[i + 1, 0] - xy[i, 0]), xy[i, 1] + t * (xy[i + 1, 1] - xy[i, 1])


@numba.njit(cache=True)
def _near(xy: np.ndarray, px: float, py: float, hint: int, window: int) -> tuple[int, float]:
    """The segment nearest (px, py) and its parameter: on the whole centreline where ``hint`` < 0, else within
    ``window`` segments of ``hint``."""
    n = xy.shape[0] - 1
    lo, hi = (0, n) if hint < 0 else (max(hint - window, 0), min(hint + window + 1, n))
    _, i, t = _nearest(xy, px, py, lo, hi)
    return i, t


@numba.njit(cache=True)
def _window(s: np.ndarray, travel: float) -> int:
    """Segments enough to cover ``travel`` metres at the centreline's finest spacing, with a margin."""
    spacing = np.inf
    for i in range(len(s) - 1):
        spacing = min(spacing, s[i + 1] - s[i])
    return int(travel / spacing) + 4


@numba.njit(cache=True)
def pursuit_steer(xy: np.ndarray, s: np.ndarray, state: np.ndarray, wheelbase: float, lr: float, steer_max: float,
                  lookahead_time: float, lookahead_min: float, hint: int = -1,
                  window: int = 0) -> tuple[float, int]:
    """Pure pursuit's front steering [rad] towards the centreline's point one look-ahead (``lookahead_time``
    seconds of travel, at least ``lookahead_min`` metres) beyond the rear axle, and the rear axle's segment (the
    ``hint`` of the next call, searched within ``window`` segments of it)."""
    h = state[3]
    rx, ry = state[0] - lr * math.cos(h), state[1] - lr * math.sin(h)
    i, t = _near(xy, rx, ry, hint, window)
    tx, ty = point_at(xy, s, _on_segment(xy, s, rx, ry, i, t)[0] + max(lookahead_min, lookahead_time * state[2]))
    alpha = math.atan2(ty - ry, tx - rx) - h
    steer = math.atan2(2.0 * wheelbase * math.sin(alpha), max(math.hypot(tx - rx, ty - ry), 1e-6))
    return min(max(steer, -steer_max), steer_max), i


@numba.njit(cache=True)
def project_tracks(xy: np.ndarray, s: np.ndarray, points: np.ndarray,
                   window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project` of each track of points (M, K, 2): arc lengths, lateral offsets and directions, (M, K)
    each. A track's first point is searched on the whole centreline, each next one within ``window`` segments of
    where the point before it was (a predicted track moves less than that in one step)."""
    m, k, n = points.shape[0], points.shape[1], xy.shape[0] - 1
    out_s, out_d, out_h = np.empty((m, k)), np.empty((m, k)), np.empty((m, k))
    for j in range(m):
        i = 0
        for q in range(k):
            px, py = points[j, q, 0], points[j, q, 1]
            lo, hi = (0, n) if q == 0 else (max(i - window, 0), min(i + window + 1, n))
            _, i, t = _nearest(xy, px, py, lo, hi)
            out_s[j, q], out_d[j, q], out_h[j, q] = _on_segment(xy, s, px, py, i, t)
    return out_s, out_d, out_h


@numba.njit(cache=True)
def idm_rollout(ego: np.ndarray, xy: np.ndarray, s: np.ndarray, s_obs: np.ndarray, inside: np.ndarray,
                v_along: np.ndarray, obs_length: np.ndarray, zone_s: np.ndarray, zone_out: np.ndarray,
                idm: np.ndarray, car: np.ndarray, dt: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The IDM with pure pursuit rolled out over ``horizon`` steps (:mod:`hctrl_sumo.planning.idm`).

    :param s_obs, inside, v_along: (M, H+1) each obstacle's predicted arc length, whether it is in the ego's
        corridor, and its speed along the route, at each step.
    :param obs_length: (M,) their lengths. :param zone_s, zone_out: (Z,) the near edges of the conflict zones the
        ego yields at [m] and the step from which each is free.
    :param idm: v_ref, time_headway, min_gap, accel, decel, exponent, lookahead_time, lookahead_min.
    :param car: length, wheelbase, lr, accel_max, brake_max, steer_max, speed_max.
    :returns: states (H+1, 4) and controls (H, 2).
    """
    v0, headway, min_gap, accel, decel, expo, la_time, la_min = idm[0], idm[1], idm[2], idm[3], idm[4], idm[5], \
        idm[6], idm[7]
    length, wheelbase, lr, accel_max, brake_max, steer_max, speed_max = car[0], car[1], car[2], car[3], car[4], \
        car[5], car[6]
    plan = np.empty((horizon + 1, 4))
    controls = np.empty((horizon, 2))
    plan[0] = ego
    root = 2.0 * math.sqrt(accel * decel)
    window = _window(s, speed_max * dt + lr)
    here, rear = -1, -1
    for k in range(horizon):
        v = plan[k, 2]
        here, t = _near(xy, plan[k, 0], plan[k, 1], here, window)
        s_k = _on_segment(xy, s, plan[k, 0], plan[k, 1], here, t)[0]
        gap, dv = np.inf, 0.0
        for j in range(s_obs.shape[0]):
            if inside[j, k] and s_obs[j, k] > s_k:
                g = s_obs[j, k] - s_k - 0.5 * (length + obs_length[j])
                if g < gap:
                    gap, dv = g, v - v_along[j, k]
        for z in range(zone_s.shape[0]):
            g = zone_s[z] - s_k - 0.5 * length
            if k < zone_out[z] and g < gap:
                gap, dv = g, v
        free = 1.0 - (v / v0) ** expo if v0 > 0.0 else -np.inf
        a = accel * max(free, -decel / accel)
        if gap < np.inf:
            wanted = min_gap + max(v * headway + v * dv / root, 0.0)
            a -= accel * (wanted / max(gap, 0.1)) ** 2
        controls[k, 0] = min(max(a, -brake_max), accel_max)
        controls[k, 1], rear = pursuit_steer(xy, s, plan[k], wheelbase, lr, steer_max, la_time, la_min, rear, window)
        plan[k + 1] = _limited_step(plan[k], controls[k, 0], controls[k, 1], wheelbase, lr, dt, accel_max,
                                    brake_max, steer_max, speed_max)
    return plan, controls


@numba.njit(cache=True)
def pursue(ego: np.ndarray, xy: np.ndarray, s: np.ndarray, car: np.ndarray, lookahead_time: float,
           lookahead_min: float, dt: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The centreline followed at the current speed over ``horizon`` steps: states (H+1, 4), controls (H, 2).

    :param car: as :func:`idm_rollout`'s."""
    plan = np.empty((horizon + 1, 4))
    controls = np.zeros((horizon, 2))
    plan[0] = ego
    window, rear = _window(s, car[6] * dt), -1
    for k in range(horizon):
        controls[k, 1], rear = pursuit_steer(xy, s, plan[k], car[1], car[2], car[5], lookahead_time, lookahead_min,
                                             rear, window)
        plan[k + 1] = _limited_step(plan[k], 0.0, controls[k, 1], car[1], car[2], dt, car[3], car[4], car[5],
                                    car[6])
    return plan, controls


def car_array(vehicle: VehicleParams) -> np.ndarray:
    """The ``car`` argument of the roll-outs."""
    return np.array([vehicle.length, vehicle.wheelbase, vehicle.lr, vehicle.accel_max, vehicle.brake_max,
                     vehicle.steer_max, vehicle.speed_max])
