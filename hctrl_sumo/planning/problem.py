"""The local finite-horizon problem built from a :class:`Scene`, shared by CILQR and the IPOPT reference.

:func:`build_problem` crops and resamples the reference path and the road edges around the ego, predicts the
obstacles and sizes their keep-out ellipses, so that both solvers see exactly the same numbers.
:func:`objective` and :func:`constraint_values` are the problem's objective and constraints in plain numpy,
used to compare the solvers.
See :mod:`hctrl_sumo.planning.params` for the problem's statement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.scene import Scene
from hctrl_sumo.vehicle.bicycle import VehicleParams, advance

# Layout of the flat parameter vector handed to the compiled solver.
P_DT, P_WHEELBASE, P_LR, P_OFFSET, P_RADIUS = 0, 1, 2, 3, 4
P_ACCEL_MAX, P_BRAKE_MAX, P_STEER_MAX, P_SPEED_MAX, P_VREF = 5, 6, 7, 8, 9
P_W_LAT, P_W_SPEED, P_W_ACCEL, P_W_STEER, P_W_ACCEL_RATE, P_W_STEER_RATE = 10, 11, 12, 13, 14, 15
P_Q1_OBS, P_Q2_OBS, P_Q1_ROAD, P_Q2_ROAD, P_Q1_ACC, P_Q2_ACC = 16, 17, 18, 19, 20, 21
P_Q1_STEER, P_Q2_STEER, P_Q1_SPEED, P_Q2_SPEED, P_ROAD_MARGIN, P_HALF_WIDTH = 22, 23, 24, 25, 26, 27
N_PARAMS = 28


@dataclass(frozen=True)
class Problem:
    """One replan's data (all float64).

    :param x0: (4,) ego state. :param u_prev: (2,) control applied at the previous step.
    :param prm: (N_PARAMS,) flat parameters (see the ``P_*`` indices).
    :param path: (P, 2) reference polyline window; its end segments count as extended to infinity.
    :param obs_xy: (M, H+1, 2) predicted obstacle centres. :param obs_cs: (M, H+1, 2) their (cos, sin) heading.
    :param obs_ab: (M, 2) keep-out ellipse semi-axes (longitudinal, lateral) [m].
    :param left: (Kl, 2) left road edge window (Kl = 0 without one). :param right: (Kr, 2) likewise.
    :param obs_boxes: (M0, 5) x, y, heading, length, width of each obstacle's body at step 1 (predicted).
    :param ego_size: (2,) the ego's length and width [m]. A plan has failed at its first step when these bodies
        overlap (the keep-out zones above are larger than the bodies).
    """

    x0: np.ndarray
    u_prev: np.ndarray
    prm: np.ndarray
    path: np.ndarray
    obs_xy: np.ndarray
    obs_cs: np.ndarray
    obs_ab: np.ndarray
    left: np.ndarray
    right: np.ndarray
    obs_boxes: np.ndarray
    ego_size: np.ndarray

    @property
    def horizon(self) -> int:
        return self.obs_xy.shape[1] - 1

    @property
    def dt(self) -> float:
        return float(self.prm[P_DT])


def make_params(vehicle: VehicleParams, weights: CostWeights, barrier: BarrierParams, safety: SafetyParams,
                dt: float, v_ref: float) -> np.ndarray:
    """The flat parameter vector for the compiled solver."""
    prm = np.zeros(N_PARAMS)
    prm[P_DT] = dt
    prm[P_WHEELBASE] = vehicle.wheelbase
    prm[P_LR] = vehicle.lr
    prm[P_OFFSET] = vehicle.circle_offset
    prm[P_RADIUS] = vehicle.circle_radius
    prm[P_ACCEL_MAX] = vehicle.accel_max
    prm[P_BRAKE_MAX] = vehicle.brake_max
    prm[P_STEER_MAX] = vehicle.steer_max
    prm[P_SPEED_MAX] = vehicle.speed_max
    prm[P_VREF] = v_ref
    prm[P_W_LAT:P_W_STEER_RATE + 1] = (weights.lateral, weights.speed, weights.accel, weights.steer,
                                       weights.accel_rate, weights.steer_rate)
    prm[P_Q1_OBS:P_Q2_SPEED + 1] = (barrier.obstacle_q1, barrier.obstacle_q2, barrier.road_q1, barrier.road_q2,
                                    barrier.accel_q1, barrier.accel_q2, barrier.steer_q1, barrier.steer_q2,
                                    barrier.speed_q1, barrier.speed_q2)
    prm[P_ROAD_MARGIN] = safety.road_margin
    prm[P_HALF_WIDTH] = vehicle.width / 2.0
    return prm


@numba.njit(cache=True)
def _arc_position(xy: np.ndarray, s: np.ndarray, p: np.ndarray) -> float:
    """Arc length of the point of polyline (xy, s) nearest to p (end segments extended)."""
    n = xy.shape[0] - 1
    best = 1e300
    best_s = 0.0
    for i in range(n):
        dx = xy[i + 1, 0] - xy[i, 0]
        dy = xy[i + 1, 1] - xy[i, 1]
        t = ((p[0] - xy[i, 0]) * dx + (p[1] - xy[i, 1]) * dy) / (dx * dx + dy * dy)
        if i > 0:
            t = max(t, 0.0)
        if i < n - 1:
            t = min(t, 1.0)
        ex = p[0] - xy[i, 0] - t * dx
        ey = p[1] - xy[i, 1] - t * dy
        d2 = ex * ex + ey * ey
        if d2 < best:
            best = d2
            best_s = s[i] + t * (s[i + 1] - s[i])
    return best_s


@numba.njit(cache=True)
def _points_at(xy: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Points of polyline (xy, s) at arc lengths ``at`` (increasing), end segments extended."""
    out = np.empty((at.shape[0], 2))
    i = 0
    n = xy.shape[0] - 1
    for k in range(at.shape[0]):
        while i < n - 1 and at[k] > s[i + 1]:
            i += 1
        while i > 0 and at[k] < s[i]:
            i -= 1
        t = (at[k] - s[i]) / (s[i + 1] - s[i])
        out[k, 0] = xy[i, 0] + t * (xy[i + 1, 0] - xy[i, 0])
        out[k, 1] = xy[i, 1] + t * (xy[i + 1, 1] - xy[i, 1])
    return out


@numba.njit(cache=True)
def _path_window(xy: np.ndarray, s: np.ndarray, ego: np.ndarray, behind: float, ahead: float, n: int) -> np.ndarray:
    """The reference path's window: ``n`` points evenly spaced from ``behind`` [m] before the ego's nearest arc
    position to ``ahead`` after it (the arc lengths as ``np.linspace`` makes them, to the last bit)."""
    s0 = _arc_position(xy, s, ego)
    start = s0 - behind
    stop = s0 + ahead
    at = np.empty(n)
    step = (stop - start) / (n - 1)
    for i in range(n):
        at[i] = (float(i) / (n - 1)) * (stop - start) + start if step == 0.0 else float(i) * step + start
    at[n - 1] = stop
    return _points_at(xy, s, at)


@numba.njit(cache=True)
def _bound_window(bound: np.ndarray, cx: float, cy: float, radius: float, n: int) -> np.ndarray:
    m = bound.shape[0]
    i0 = 0
    best = 1e300
    for i in range(m):
        d2 = (bound[i, 0] - cx) ** 2 + (bound[i, 1] - cy) ** 2
        if d2 < best:
            best = d2
            i0 = i
    r2 = radius * radius
    if best > r2:
        return np.zeros((0, 2))
    lo = i0
    hi = i0
    while lo > 0 and (bound[lo - 1, 0] - cx) ** 2 + (bound[lo - 1, 1] - cy) ** 2 <= r2:
        lo -= 1
    while hi < m - 1 and (bound[hi + 1, 0] - cx) ** 2 + (bound[hi + 1, 1] - cy) ** 2 <= r2:
        hi += 1
    lo = max(lo - 1, 0)
    hi = min(hi + 1, m - 1)
    s = np.zeros(hi - lo + 1)
    for i in range(lo + 1, hi + 1):
        s[i - lo] = s[i - lo - 1] + math.hypot(bound[i, 0] - bound[i - 1, 0], bound[i, 1] - bound[i - 1, 1])
    if s[-1] <= 1e-9:
        return np.zeros((0, 2))
    piece = bound[lo:hi + 1]
    keep = np.ones(piece.shape[0], dtype=np.bool_)
    for i in range(1, piece.shape[0]):
        keep[i] = s[i] - s[i - 1] > 1e-9
    return _points_at(piece[keep], s[keep], np.linspace(0.0, s[-1], n))


def bound_window(bound: np.ndarray | None, centre: np.ndarray, radius: float, n: int) -> np.ndarray:
    """The contiguous part of a road edge within ``radius`` [m] of ``centre`` around its nearest vertex (plus
    one vertex each side), resampled to ``n`` points; (0, 2) when there is no edge or none of it is that close."""
    if bound is None:
        return np.zeros((0, 2))
    return _bound_window(bound, float(centre[0]), float(centre[1]), float(radius), int(n))


@numba.njit(cache=True)
def _axes(obstacles: np.ndarray, r: float, margin: float, time_gap: float) -> np.ndarray:
    out = np.empty((obstacles.shape[0], 2))
    for j in range(obstacles.shape[0]):
        out[j, 0] = obstacles[j, 4] / 2 + r + margin + time_gap * abs(obstacles[j, 2])
        out[j, 1] = obstacles[j, 5] / 2 + r + margin
    return out


def ellipse_axes(obstacles: np.ndarray, vehicle: VehicleParams, safety: SafetyParams) -> np.ndarray:
    """Keep-out semi-axes (M, 2) [m] for obstacles (M, 6): longitudinal grows with the obstacle's speed."""
    return _axes(np.ascontiguousarray(obstacles, dtype=np.float64), vehicle.circle_radius, safety.margin,
                 safety.time_gap)


@numba.njit(cache=True)
def obstacle_discs(obstacles: np.ndarray, xy: np.ndarray, heading: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each obstacle's box as a row of discs along its axis, every disc covering its slice of the box.

    :param obstacles: (M, 6) as in :class:`Scene`. :param xy: (M, K, 2) predicted centres. :param heading: (M, K).
    :returns: disc obstacles (D, 6) (x, y, v, heading, diameter, diameter), their centres (D, K, 2) and headings
        (D, K): an obstacle of length L and width W gives ``ceil(L / W) + 1`` discs of radius
        ``hypot(L / (2 n), W / 2)``, the half-diagonal of each slice, so the discs' union contains the box.
    """
    discs, centres, cs = _disc_table(obstacles, xy, _cos_sin(heading))
    headings = np.empty((discs.shape[0], xy.shape[1]))
    d = 0
    for j in range(xy.shape[0]):
        for k in range(_disc_count(obstacles, j)):
            headings[d, :] = heading[j, :]
            d += 1
    return discs, centres, headings


@numba.njit(cache=True, inline="always")
def _disc_count(obstacles: np.ndarray, j: int) -> int:
    return np.int64(math.ceil(obstacles[j, 4] / obstacles[j, 5]) + 1)


@numba.njit(cache=True)
def _disc_table(obstacles: np.ndarray, xy: np.ndarray, cs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`obstacle_discs` from the obstacles' headings' cosines and sines ``cs`` (M, K, 2): the discs
    (D, 6), their centres (D, K, 2), and their headings' cosines and sines (D, K, 2) (each disc's its obstacle's)."""
    m, steps = xy.shape[0], xy.shape[1]
    total = 0
    for j in range(m):
        total += _disc_count(obstacles, j)
    discs = np.empty((total, 6))
    centres = np.empty((total, steps, 2))
    disc_cs = np.empty((total, steps, 2))
    d = 0
    for j in range(m):
        length, width, n = obstacles[j, 4], obstacles[j, 5], _disc_count(obstacles, j)
        piece = length / n
        radius = math.hypot(0.5 * piece, 0.5 * width)
        for k in range(n):
            offset = -0.5 * length + (k + 0.5) * piece  # along the obstacle's axis [m]
            discs[d, :] = obstacles[j, :]
            discs[d, 4] = discs[d, 5] = 2.0 * radius
            for t in range(steps):
                c = cs[j, t, 0]
                s = cs[j, t, 1]
                centres[d, t, 0] = xy[j, t, 0] + offset * c
                centres[d, t, 1] = xy[j, t, 1] + offset * s
                disc_cs[d, t, 0] = c
                disc_cs[d, t, 1] = s
            d += 1
    return discs, centres, disc_cs


@numba.njit(cache=True)
def _cos_sin(heading: np.ndarray) -> np.ndarray:
    out = np.empty((heading.shape[0], heading.shape[1], 2))
    for j in range(heading.shape[0]):
        for t in range(heading.shape[1]):
            out[j, t, 0] = math.cos(heading[j, t])
            out[j, t, 1] = math.sin(heading[j, t])
    return out


@numba.njit(cache=True)
def _boxes(obstacles: np.ndarray, xy: np.ndarray, heading: np.ndarray, step: int) -> np.ndarray:
    out = np.empty((obstacles.shape[0], 5))
    for j in range(obstacles.shape[0]):
        out[j, 0] = xy[j, step, 0]
        out[j, 1] = xy[j, step, 1]
        out[j, 2] = heading[j, step]
        out[j, 3] = obstacles[j, 4]
        out[j, 4] = obstacles[j, 5]
    return out


def build_problem(scene: Scene, v_ref: float, u_prev: np.ndarray, vehicle: VehicleParams, weights: CostWeights,
                  barrier: BarrierParams, safety: SafetyParams, solver: SolverParams, dt: float,
                  horizon: int, prm: np.ndarray | None = None) -> Problem:
    """Assemble the local problem for one replan of a controller with reference speed ``v_ref`` [m/s].

    :param prm: the flat parameters when already made by :func:`make_params` with the same arguments.
    """
    ego = scene.ego
    n_path = max(2, int(round((solver.path_behind + solver.path_ahead) / solver.path_spacing)) + 1)
    window = _path_window(scene.path.xy, scene.path.s, ego, float(solver.path_behind), float(solver.path_ahead),
                          n_path)
    xy, heading = predict(scene, horizon, dt, solver.predictor)
    xy, heading = np.ascontiguousarray(xy), np.ascontiguousarray(heading)
    obstacles = scene.obstacles
    boxes = _boxes(obstacles, xy, heading, min(1, horizon))
    cs = _cos_sin(heading)
    if safety.obstacle_shape == "discs" and len(obstacles):
        obstacles, xy, cs = _disc_table(obstacles, xy, cs)
    reach = solver.path_ahead + vehicle.length
    return Problem(
        x0=ego.copy(),
        u_prev=np.asarray(u_prev, dtype=np.float64).copy(),
        prm=make_params(vehicle, weights, barrier, safety, dt, v_ref) if prm is None else prm,
        path=window,
        obs_xy=xy,
        obs_cs=cs,
        obs_ab=_axes(obstacles, vehicle.circle_radius, safety.margin, safety.time_gap),
        left=bound_window(scene.left_bound, ego, reach, solver.bound_points),
        right=bound_window(scene.right_bound, ego, reach, solver.bound_points),
        obs_boxes=boxes,
        ego_size=np.array([vehicle.length, vehicle.width]),
    )


def _to_segments(p: np.ndarray, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points (K, 2) and a polyline whose end segments are extended: each point relative to each segment's
    start (K, S, 2), the segments (S, 2), and the squared distances (K, S) to each segment."""
    a = poly[:-1]
    d = np.diff(poly, axis=0)
    seg2 = np.einsum("ij,ij->i", d, d)
    rel = p[:, None, :] - a[None]
    t = np.einsum("kij,ij->ki", rel, d) / seg2
    t[:, 1:] = np.maximum(t[:, 1:], 0.0)
    t[:, :-1] = np.minimum(t[:, :-1], 1.0)
    diff = rel - t[..., None] * d[None]
    return rel, d, np.einsum("kij,kij->ki", diff, diff)


def polyline_sqdist(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Squared distance [m^2] of points (K, 2) to a polyline whose end segments are extended."""
    return np.min(_to_segments(p, poly)[2], axis=1)


def polyline_signed_distance(p: np.ndarray, poly: np.ndarray, side: float) -> np.ndarray:
    """Signed distance [m] of points (K, 2) to a road edge: positive on the road's side.

    :param side: +1 for a right edge (road on its left), -1 for a left edge (road on its right).
    """
    rel, d, dist2 = _to_segments(p, poly)
    i = np.argmin(dist2, axis=1)
    k = np.arange(len(p))
    cross = d[i, 0] * rel[k, i, 1] - d[i, 1] * rel[k, i, 0]
    return np.sqrt(dist2[k, i]) * np.where(side * cross >= 0, 1.0, -1.0)


def ego_circles(states: np.ndarray, offset: float) -> np.ndarray:
    """Centres (K, 2, 2) [m] of the two ego circles for states (K, 4)."""
    c = np.stack([np.cos(states[:, 3]), np.sin(states[:, 3])], axis=-1)
    return np.stack([states[:, :2] + offset * c, states[:, :2] - offset * c], axis=1)


def objective(problem: Problem, states: np.ndarray, controls: np.ndarray) -> float:
    """The problem's objective (no barrier terms) for states (H+1, 4) and controls (H, 2)."""
    prm = problem.prm
    x = states[1:]
    cost = prm[P_W_LAT] * float(np.sum(polyline_sqdist(x[:, :2], problem.path)))
    cost += prm[P_W_SPEED] * float(np.sum((x[:, 2] - prm[P_VREF]) ** 2))
    cost += prm[P_W_ACCEL] * float(np.sum(controls[:, 0] ** 2)) + prm[P_W_STEER] * float(np.sum(controls[:, 1] ** 2))
    du = np.diff(np.vstack([problem.u_prev, controls]), axis=0) / prm[P_DT]
    cost += prm[P_W_ACCEL_RATE] * float(np.sum(du[:, 0] ** 2)) + prm[P_W_STEER_RATE] * float(np.sum(du[:, 1] ** 2))
    return cost


def constraint_values(problem: Problem, states: np.ndarray, controls: np.ndarray) -> dict[str, np.ndarray]:
    """Every constraint ``g <= 0`` of the problem, by kind, for states (H+1, 4) and controls (H, 2).

    Obstacle and road values are indexed by step (1..H) first; a positive value is a violation.
    """
    prm = problem.prm
    x = states[1:]
    out = {
        "accel": np.concatenate([controls[:, 0] - prm[P_ACCEL_MAX], -prm[P_BRAKE_MAX] - controls[:, 0]]),
        "steer": np.abs(controls[:, 1]) - prm[P_STEER_MAX],
        "speed": np.concatenate([x[:, 2] - prm[P_SPEED_MAX], -x[:, 2]]),
    }
    circles = ego_circles(x, prm[P_OFFSET])
    if len(problem.obs_ab):
        rel = circles[:, :, None, :] - problem.obs_xy[:, 1:].transpose(1, 0, 2)[:, None]
        cs = problem.obs_cs[:, 1:].transpose(1, 0, 2)[:, None]
        dx = rel[..., 0] * cs[..., 0] + rel[..., 1] * cs[..., 1]
        dy = -rel[..., 0] * cs[..., 1] + rel[..., 1] * cs[..., 0]
        out["obstacle"] = 1.0 - (dx / problem.obs_ab[:, 0]) ** 2 - (dy / problem.obs_ab[:, 1]) ** 2
    else:
        out["obstacle"] = np.zeros((len(x), 2, 0))
    need = prm[P_HALF_WIDTH] + prm[P_ROAD_MARGIN]
    road = []
    for poly, side in ((problem.left, -1.0), (problem.right, 1.0)):
        if len(poly):
            sd = polyline_signed_distance(circles.reshape(-1, 2), poly, side).reshape(len(x), 2)
            road.append(need - sd)
    out["road"] = np.stack(road, axis=-1) if road else np.zeros((len(x), 2, 0))
    return out


def max_violation(problem: Problem, states: np.ndarray, controls: np.ndarray) -> float:
    """Largest constraint value (<= 0 when the plan is feasible)."""
    vals = constraint_values(problem, states, controls)
    return max((float(v.max()) for v in vals.values() if v.size), default=-math.inf)


def simulate(problem: Problem, controls: np.ndarray) -> np.ndarray:
    """States (H+1, 4) of the problem's model (exact bicycle step, no limits) under ``controls``."""
    prm = problem.prm
    out = np.empty((len(controls) + 1, 4))
    out[0] = problem.x0
    for k, (a, d) in enumerate(controls):
        out[k + 1] = advance(*out[k], a, d, prm[P_WHEELBASE], prm[P_LR], prm[P_DT])
    return out

