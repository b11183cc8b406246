"""Compiled inner loops of CILQR: rollout, cost with barriers and its quadratisation, backward and forward pass.

The state is augmented with the previous control, ``z = (x, y, v, heading, a_prev, delta_prev)``, so that the
control-rate cost is a stage cost like any other. Constraints enter as barriers ``q1 * exp(q2 * g)`` whose
Hessian is taken in the Gauss-Newton form ``q1 q2^2 exp(q2 g) grad(g) grad(g)^T`` (positive semi-definite), as
in CILQR. Controls are clipped to their limits in every rollout, and the speed never falls below 0 (the exact
bicycle step stops the car instead). See :mod:`hctrl_sumo.planning.params` for the problem.

The loops over the horizon run in functions compiled without numba's reference counting (``_nrt=False``):
counted, every array handed to a function or sliced in a loop costs two atomic operations, which took about
half of a solve's time. Those functions allocate nothing and return no array (an array returned from one would
be freed twice); the functions that allocate (:func:`solve`, :func:`best_guess`, ...) call them, and the cost
terms they share are inlined into them (``inline="always"``). The arithmetic is the same, in the same order.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hctrl_sumo.planning.problem import (P_ACCEL_MAX, P_BRAKE_MAX, P_DT, P_LR, P_OFFSET, P_Q1_ACC, P_Q1_OBS,
                                         P_Q1_ROAD, P_Q1_SPEED, P_Q1_STEER, P_Q2_ACC, P_Q2_OBS, P_Q2_ROAD,
                                         P_Q2_SPEED, P_Q2_STEER, P_HALF_WIDTH, P_ROAD_MARGIN, P_SPEED_MAX,
                                         P_STEER_MAX, P_VREF, P_W_ACCEL, P_W_ACCEL_RATE, P_W_LAT, P_W_SPEED,
                                         P_W_STEER, P_W_STEER_RATE, P_WHEELBASE)
from hctrl_sumo.vehicle.bicycle import advance, advance_jac
from hctrl_sumo.vehicle.boxes import overlap

NX = 6
NU = 2
# exp(q2 g) below exp(-BARRIER_CUTOFF) is negligible: skip the term (far obstacles cost nothing to evaluate)
BARRIER_CUTOFF = 30.0

KIND_ACCEL, KIND_STEER, KIND_SPEED, KIND_OBSTACLE, KIND_ROAD = 0, 1, 2, 3, 4

STATUS_CONVERGED = 0
STATUS_ITERATION_LIMIT = 1
STATUS_STALLED = 2
STATUS_NONFINITE = 3


@numba.njit(cache=True, inline="always")
def _segment(px: float, py: float, poly: np.ndarray, i: int) -> tuple[float, float, float, bool]:
    n = poly.shape[0] - 1
    ax = poly[i, 0]
    ay = poly[i, 1]
    dx = poly[i + 1, 0] - ax
    dy = poly[i + 1, 1] - ay
    t = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)
    vert = False
    if t < 0.0 and i > 0:
        t = 0.0
        vert = True
    elif t > 1.0 and i < n - 1:
        t = 1.0
        vert = True
    qx = ax + t * dx
    qy = ay + t * dy
    return qx, qy, (px - qx) * (px - qx) + (py - qy) * (py - qy), vert


@numba.njit(cache=True, inline="always")
def nearest_on_polyline(px: float, py: float, poly: np.ndarray, hint: int) -> tuple[float, float, float, bool, int]:
    """Nearest point (qx, qy) on a polyline whose end segments are extended, its squared distance, whether it
    lies on a vertex (the projection was clamped), and the segment index.

    The search walks from segment ``hint`` to neighbours while they come closer: the windows it is used on are
    short and smooth, so the distance along them has one minimum and the walk finds the global nearest point.
    """
    n = poly.shape[0] - 1
    i = min(max(hint, 0), n - 1)
    qx, qy, d2, vert = _segment(px, py, poly, i)
    moved = False
    while i < n - 1:
        ax, ay, a2, av = _segment(px, py, poly, i + 1)
        if a2 >= d2:
            break
        i += 1
        qx, qy, d2, vert = ax, ay, a2, av
        moved = True
    if not moved:
        while i > 0:
            ax, ay, a2, av = _segment(px, py, poly, i - 1)
            if a2 >= d2:
                break
            i -= 1
            qx, qy, d2, vert = ax, ay, a2, av
    return qx, qy, d2, vert, i


@numba.njit(cache=True, _nrt=False)
def nearest_segment(px: float, py: float, poly: np.ndarray) -> int:
    """Index of the polyline segment nearest to (px, py), by a full search."""
    best = 1e300
    bi = 0
    for i in range(poly.shape[0] - 1):
        d2 = _segment(px, py, poly, i)[2]
        if d2 < best:
            best = d2
            bi = i
    return bi


@numba.njit(cache=True, _nrt=False)
def start_hints(z0: np.ndarray, prm: np.ndarray, path: np.ndarray, left: np.ndarray, right: np.ndarray,
                hints: np.ndarray) -> None:
    """Search hints for a trajectory from z0: nearest path segment, then each (edge, circle) pair's segment."""
    hints[0] = nearest_segment(z0[0], z0[1], path)
    c = math.cos(z0[3])
    s = math.sin(z0[3])
    off = prm[P_OFFSET]
    for ci in range(2):
        side = 1.0 if ci == 0 else -1.0
        cx = z0[0] + side * off * c
        cy = z0[1] + side * off * s
        if left.shape[0] >= 2:
            hints[1 + ci] = nearest_segment(cx, cy, left)
        if right.shape[0] >= 2:
            hints[3 + ci] = nearest_segment(cx, cy, right)


@numba.njit(cache=True, inline="always")
def _exp_barrier(q1: float, exponent: float) -> float:
    return q1 * math.exp(exponent) if exponent > -BARRIER_CUTOFF else 0.0


_POSE_INDEX = (0, 1, 3)
"""The state entries a pose constraint depends on: x, y, heading."""


@numba.njit(cache=True, inline="always")
def _add_pose_barrier(q1: float, q2: float, g: float, g0: float, g1: float, g3: float, derive: bool,
                      lx: np.ndarray, lxx: np.ndarray, k: int) -> float:
    """The exponential barrier ``q1 exp(q2 g)`` of a constraint of the position and heading only (gradient ``g0,
    g1, 0, g3, 0, 0``); with ``derive`` its gradient and Gauss-Newton Hessian added at row ``k`` of ``lx``, ``lxx``."""
    b = q1 * math.exp(q2 * g)
    if derive:
        c = q2 * b
        cc = q2 * q2 * b
        grad = (g0, g1, g3)
        for a in range(3):
            ga = grad[a]
            if ga == 0.0:
                continue
            i = _POSE_INDEX[a]
            lx[k, i] += c * ga
            for e in range(3):
                ge = grad[e]
                if ge != 0.0:  # zero entries of the gradient add nothing
                    lxx[k, i, _POSE_INDEX[e]] += cc * ga * ge
    return b


# columns of a packed obstacle table (see pack_obstacles)
O_X, O_Y, O_COS, O_SIN, O_IA2, O_IB2, O_A, O_B, O_REACH2 = 0, 1, 2, 3, 4, 5, 6, 7, 8
N_OBS_COLUMNS = 9


@numba.njit(cache=True)
def pack_obstacles(obs_xy: np.ndarray, obs_cs: np.ndarray, obs_ab: np.ndarray, q2: float, z0: np.ndarray,
                   prm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles the ego starting at ``z0`` can reach, step by step: a table (H+1, M, 9) whose step ``k``
    holds ``counts[k]`` rows (centre, heading's cos and sin, ``1/a^2``, ``1/b^2``, ``a``, ``b``, and the squared
    distance beyond which the barrier of steepness ``q2`` is below its cutoff), and ``counts`` (H+1,).

    Beyond that reach ``q2 g <= -BARRIER_CUTOFF`` holds with a margin (g <= 1 - d^2 / max(a, b)^2), so the
    barrier would be skipped anyway. An obstacle is left out of step ``k`` when it is beyond that reach of every
    point the ego's circles can be at: the ego's centre moves at most ``v0 t + accel_max t^2 / 2`` in ``t``
    (speed never grows faster, and a step's chord is no longer than its arc), its circles ``offset`` from it. So
    what is left out costs nothing under any controls, and one step's obstacles lie next to each other."""
    m, steps = obs_xy.shape[0], obs_xy.shape[1]
    out = np.empty((steps, m, N_OBS_COLUMNS))
    counts = np.zeros(steps, dtype=np.int64)
    reach = np.empty(m)
    for j in range(m):
        a, b = obs_ab[j, 0], obs_ab[j, 1]
        reach[j] = max(a, b) ** 2 * (1.0 + BARRIER_CUTOFF / q2) * (1.0 + 1e-6) if q2 > 0.0 else np.inf
    v0 = max(z0[2], 0.0)
    for k in range(steps):
        t = k * prm[P_DT]
        ego_reach = v0 * t + 0.5 * prm[P_ACCEL_MAX] * t * t + prm[P_OFFSET]
        n = 0
        for j in range(m):
            dx = obs_xy[j, k, 0] - z0[0]
            dy = obs_xy[j, k, 1] - z0[1]
            far = ego_reach + math.sqrt(reach[j])
            if dx * dx + dy * dy > far * far * (1.0 + 1e-9) + 1e-9:
                continue
            a, b = obs_ab[j, 0], obs_ab[j, 1]
            out[k, n, O_X] = obs_xy[j, k, 0]
            out[k, n, O_Y] = obs_xy[j, k, 1]
            out[k, n, O_COS] = obs_cs[j, k, 0]
            out[k, n, O_SIN] = obs_cs[j, k, 1]
            out[k, n, O_IA2] = 1.0 / (a * a)
            out[k, n, O_IB2] = 1.0 / (b * b)
            out[k, n, O_A] = a
            out[k, n, O_B] = b
            out[k, n, O_REACH2] = reach[j]
            n += 1
        counts[k] = n
    return out, counts


@numba.njit(cache=True, inline="always")
def _edge_term(cx: float, cy: float, dcx: float, dcy: float, poly: np.ndarray, road_side: float, h: int,
               hints: np.ndarray, need: float, q1r: float, q2r: float, derive: bool, lx: np.ndarray,
               lxx: np.ndarray, k: int, track: bool, worst: np.ndarray) -> float:
    """The road-edge barrier of one ego circle (centre cx, cy; its derivative by the heading dcx, dcy) and one
    edge ``poly`` (``road_side`` -1 for the left edge, 1 for the right), from search hint ``hints[h]``."""
    bqx, bqy, bd2, _, bi = nearest_on_polyline(cx, cy, poly, hints[h])
    hints[h] = bi
    ex = poly[bi + 1, 0] - poly[bi, 0]
    ey = poly[bi + 1, 1] - poly[bi, 1]
    cross = ex * (cy - poly[bi, 1]) - ey * (cx - poly[bi, 0])
    sgn = 1.0 if road_side * cross >= 0.0 else -1.0
    dist = math.sqrt(bd2)
    g = need - sgn * dist
    if track:
        worst[KIND_ROAD] = max(worst[KIND_ROAD], g)
    if q2r * g > -BARRIER_CUTOFF:
        if dist > 1e-9:
            ux = (cx - bqx) / dist
            uy = (cy - bqy) / dist
        else:
            el = math.sqrt(ex * ex + ey * ey)
            ux = -road_side * ey / el
            uy = road_side * ex / el
            sgn = 1.0
        grx = -sgn * ux
        gry = -sgn * uy
        return _add_pose_barrier(q1r, q2r, g, grx, gry, grx * dcx + gry * dcy, derive, lx, lxx, k)
    return 0.0


@numba.njit(cache=True, inline="always")
def state_cost(Z: np.ndarray, k: int, prm: np.ndarray, path: np.ndarray, obs: np.ndarray, counts: np.ndarray,
               left: np.ndarray, right: np.ndarray, derive: bool, lx: np.ndarray, lxx: np.ndarray,
               hints: np.ndarray, track: bool, worst: np.ndarray) -> tuple[float, float]:
    """(objective, barrier) cost of state ``Z[k]`` at step ``k``; with ``derive`` adds its gradient and Hessian to
    ``lx[k]``, ``lxx[k]`` (untouched without). ``obs``, ``counts`` are the :func:`pack_obstacles` table.
    ``hints`` (5,) are the polyline search hints (see :func:`start_hints`), updated for the next step. With
    ``track``, ``worst`` (the ``KIND_*`` order) is raised to this state's speed, obstacle and road constraint
    values as :func:`max_constraints` computes them, except for obstacles beyond the barrier's reach (their
    values are below ``-BARRIER_CUTOFF / q2``, far from 0)."""
    px = Z[k, 0]
    py = Z[k, 1]
    v = Z[k, 2]
    psi = Z[k, 3]
    # reference path
    w = prm[P_W_LAT]
    qx, qy, d2, vert, si = nearest_on_polyline(px, py, path, hints[0])
    hints[0] = si
    true_cost = w * d2
    if derive:
        lx[k, 0] += 2.0 * w * (px - qx)
        lx[k, 1] += 2.0 * w * (py - qy)
        if vert:
            lxx[k, 0, 0] += 2.0 * w
            lxx[k, 1, 1] += 2.0 * w
        else:
            ex = path[si + 1, 0] - path[si, 0]
            ey = path[si + 1, 1] - path[si, 1]
            el = math.sqrt(ex * ex + ey * ey)
            nx = -ey / el
            ny = ex / el
            lxx[k, 0, 0] += 2.0 * w * nx * nx
            lxx[k, 0, 1] += 2.0 * w * nx * ny
            lxx[k, 1, 0] += 2.0 * w * nx * ny
            lxx[k, 1, 1] += 2.0 * w * ny * ny
    # speed
    w = prm[P_W_SPEED]
    dv = v - prm[P_VREF]
    true_cost += w * dv * dv
    if derive:
        lx[k, 2] += 2.0 * w * dv
        lxx[k, 2, 2] += 2.0 * w
    barrier = 0.0
    q2 = prm[P_Q2_SPEED]
    g = v - prm[P_SPEED_MAX]
    if track:
        worst[KIND_SPEED] = max(worst[KIND_SPEED], g, -v)
    if q2 * g > -BARRIER_CUTOFF:
        b = prm[P_Q1_SPEED] * math.exp(q2 * g)
        if derive:
            lx[k, 2] += q2 * b
            lxx[k, 2, 2] += q2 * q2 * b
        barrier += b
    c = math.cos(psi)
    s = math.sin(psi)
    off = prm[P_OFFSET]
    q1o = prm[P_Q1_OBS]
    q2o = prm[P_Q2_OBS]
    q1r = prm[P_Q1_ROAD]
    q2r = prm[P_Q2_ROAD]
    need = prm[P_HALF_WIDTH] + prm[P_ROAD_MARGIN]
    for ci in range(2):
        side = 1.0 if ci == 0 else -1.0
        cx = px + side * off * c
        cy = py + side * off * s
        dcx = -side * off * s  # d(circle centre)/d(heading)
        dcy = side * off * c
        for j in range(counts[k]):
            rx = cx - obs[k, j, O_X]
            ry = cy - obs[k, j, O_Y]
            if rx * rx + ry * ry > obs[k, j, O_REACH2]:
                continue
            ch = obs[k, j, O_COS]
            sh = obs[k, j, O_SIN]
            lon = rx * ch + ry * sh
            lat = -rx * sh + ry * ch
            if track:
                worst[KIND_OBSTACLE] = max(worst[KIND_OBSTACLE],
                                           1.0 - (lon / obs[k, j, O_A]) ** 2 - (lat / obs[k, j, O_B]) ** 2)
            ia2 = obs[k, j, O_IA2]
            ib2 = obs[k, j, O_IB2]
            g = 1.0 - lon * lon * ia2 - lat * lat * ib2
            if q2o * g > -BARRIER_CUTOFF:
                grx = -2.0 * lon * ia2 * ch + 2.0 * lat * ib2 * sh
                gry = -2.0 * lon * ia2 * sh - 2.0 * lat * ib2 * ch
                barrier += _add_pose_barrier(q1o, q2o, g, grx, gry, grx * dcx + gry * dcy, derive, lx, lxx, k)
        if left.shape[0] >= 2:
            barrier += _edge_term(cx, cy, dcx, dcy, left, -1.0, 1 + ci, hints, need, q1r, q2r, derive, lx, lxx,
                                  k, track, worst)
        if right.shape[0] >= 2:
            barrier += _edge_term(cx, cy, dcx, dcy, right, 1.0, 3 + ci, hints, need, q1r, q2r, derive, lx, lxx,
                                  k, track, worst)
    return true_cost, barrier


@numba.njit(cache=True, inline="always")
def control_cost(Z: np.ndarray, U: np.ndarray, k: int, prm: np.ndarray, derive: bool, lx: np.ndarray,
                 lxx: np.ndarray, lu: np.ndarray, luu: np.ndarray, lux: np.ndarray) -> tuple[float, float]:
    """(objective, barrier) cost of control ``U[k]`` after the previous control ``Z[k, 4:6]``; with ``derive``
    its derivatives added at row ``k`` of ``lx``, ``lxx``, ``lu``, ``luu``, ``lux``."""
    a = U[k, 0]
    d = U[k, 1]
    idt2 = 1.0 / (prm[P_DT] * prm[P_DT])
    wa = prm[P_W_ACCEL]
    wd = prm[P_W_STEER]
    wja = prm[P_W_ACCEL_RATE] * idt2
    wjd = prm[P_W_STEER_RATE] * idt2
    ja = a - Z[k, 4]
    jd = d - Z[k, 5]
    true_cost = wa * a * a + wd * d * d + wja * ja * ja + wjd * jd * jd
    q1a = prm[P_Q1_ACC]
    q2a = prm[P_Q2_ACC]
    q1d = prm[P_Q1_STEER]
    q2d = prm[P_Q2_STEER]
    ba_hi = _exp_barrier(q1a, q2a * (a - prm[P_ACCEL_MAX]))
    ba_lo = _exp_barrier(q1a, q2a * (-prm[P_BRAKE_MAX] - a))
    bd_hi = _exp_barrier(q1d, q2d * (d - prm[P_STEER_MAX]))
    bd_lo = _exp_barrier(q1d, q2d * (-prm[P_STEER_MAX] - d))
    if derive:
        lu[k, 0] += 2.0 * wa * a + 2.0 * wja * ja + q2a * (ba_hi - ba_lo)
        lu[k, 1] += 2.0 * wd * d + 2.0 * wjd * jd + q2d * (bd_hi - bd_lo)
        luu[k, 0, 0] += 2.0 * wa + 2.0 * wja + q2a * q2a * (ba_hi + ba_lo)
        luu[k, 1, 1] += 2.0 * wd + 2.0 * wjd + q2d * q2d * (bd_hi + bd_lo)
        lux[k, 0, 4] += -2.0 * wja
        lux[k, 1, 5] += -2.0 * wjd
        lx[k, 4] += -2.0 * wja * ja
        lx[k, 5] += -2.0 * wjd * jd
        lxx[k, 4, 4] += 2.0 * wja
        lxx[k, 5, 5] += 2.0 * wjd
    return true_cost, ba_hi + ba_lo + bd_hi + bd_lo


@numba.njit(cache=True, inline="always")
def _clip_control(U: np.ndarray, k: int, prm: np.ndarray) -> None:
    U[k, 0] = min(max(U[k, 0], -prm[P_BRAKE_MAX]), prm[P_ACCEL_MAX])
    U[k, 1] = min(max(U[k, 1], -prm[P_STEER_MAX]), prm[P_STEER_MAX])


@numba.njit(cache=True, inline="always")
def _dyn(Z: np.ndarray, U: np.ndarray, k: int, prm: np.ndarray) -> None:
    """``Z[k + 1]`` from ``Z[k]`` and ``U[k]``."""
    Z[k + 1, 0], Z[k + 1, 1], Z[k + 1, 2], Z[k + 1, 3] = advance(Z[k, 0], Z[k, 1], Z[k, 2], Z[k, 3], U[k, 0],
                                                                 U[k, 1], prm[P_WHEELBASE], prm[P_LR], prm[P_DT])
    Z[k + 1, 4] = U[k, 0]
    Z[k + 1, 5] = U[k, 1]


@numba.njit(cache=True)
def total_cost(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, path: np.ndarray, obs_xy: np.ndarray,
               obs_cs: np.ndarray, obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray) -> tuple[float, float]:
    """(objective, barrier) cost of a trajectory Z (H+1, 6), U (H, 2)."""
    obs, counts = pack_obstacles(obs_xy, obs_cs, obs_ab, prm[P_Q2_OBS], Z[0], prm)
    start = np.zeros(5, dtype=np.int64)
    start_hints(Z[0], prm, path, left, right, start)
    return trajectory_cost(Z, U, prm, path, obs, counts, left, right, start, False, np.empty(5))


@numba.njit(cache=True)
def trajectory_cost(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, path: np.ndarray, obs: np.ndarray,
                    counts: np.ndarray, left: np.ndarray, right: np.ndarray, start: np.ndarray, track: bool,
                    worst: np.ndarray) -> tuple[float, float]:
    """:func:`total_cost` on the :func:`pack_obstacles` table ``obs``, ``counts``, from the search hints
    ``start`` of ``Z[0]`` (:func:`start_hints`); with ``track`` it also fills ``worst`` (5,) with what
    :func:`max_constraints` returns, in the same pass (where that is above ``-BARRIER_CUTOFF / q2``; a kind with
    every value below it may be left at -1e300), enough to tell whether any constraint is broken."""
    H = U.shape[0]
    if track:
        worst[:] = -1e300
        for k in range(H):
            worst[KIND_ACCEL] = max(worst[KIND_ACCEL], U[k, 0] - prm[P_ACCEL_MAX], -prm[P_BRAKE_MAX] - U[k, 0])
            worst[KIND_STEER] = max(worst[KIND_STEER], abs(U[k, 1]) - prm[P_STEER_MAX])
    hints = start.copy()
    # never written: the costs are taken without derivatives
    d1 = np.zeros((1, NX))
    d11 = np.zeros((1, NX, NX))
    jt, jb, _ = _cost_pass(Z, U, prm, path, obs, counts, left, right, hints, track, worst, d1, d11, np.inf)
    return jt, jb


@numba.njit(cache=True, _nrt=False)
def _cost_pass(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, path: np.ndarray, obs: np.ndarray,
               counts: np.ndarray, left: np.ndarray, right: np.ndarray, hints: np.ndarray, track: bool,
               worst: np.ndarray, d1: np.ndarray, d11: np.ndarray, bound: float) -> tuple[float, float, bool]:
    """The cost loop of :func:`trajectory_cost` (``hints`` are updated, ``d1``, ``d11`` stand for the
    derivatives, not taken). Every term is non-negative, so the sum so far only grows: it stops once that sum
    reaches ``bound``. Returns (objective, barrier, whether it went to the end)."""
    H = U.shape[0]
    jt = 0.0
    jb = 0.0
    for k in range(H + 1):
        if k > 0:
            t, b = state_cost(Z, k, prm, path, obs, counts, left, right, False, d1, d11, hints, track, worst)
            jt += t
            jb += b
        if k < H:
            t, b = control_cost(Z, U, k, prm, False, d1, d11, d1, d11, d11)
            jt += t
            jb += b
        if jt + jb >= bound:
            return jt, jb, False
    return jt, jb, True


@numba.njit(cache=True, _nrt=False)
def rollout(z0: np.ndarray, U: np.ndarray, prm: np.ndarray, Z: np.ndarray) -> None:
    """Clip U (H, 2) to the limits in place and fill Z (H+1, 6) from z0."""
    for i in range(NX):
        Z[0, i] = z0[i]
    for k in range(U.shape[0]):
        _clip_control(U, k, prm)
        _dyn(Z, U, k, prm)


@numba.njit(cache=True)
def max_constraints(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, obs_xy: np.ndarray, obs_cs: np.ndarray,
                    obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Largest value of each kind of constraint ``g <= 0`` along a trajectory (the ``KIND_*`` order); the same
    geometry as the barriers, so a value above 0 is a broken constraint."""
    out = np.full(5, -1e300)
    hints = np.zeros(5, dtype=np.int64)
    start_hints(Z[0], prm, path, left, right, hints)
    _max_constraints(Z, U, prm, obs_xy, obs_cs, obs_ab, left, right, hints, out)
    return out


@numba.njit(cache=True, _nrt=False)
def _max_constraints(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, obs_xy: np.ndarray, obs_cs: np.ndarray,
                     obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray, hints: np.ndarray,
                     out: np.ndarray) -> None:
    """:func:`max_constraints`'s loops, into ``out`` (5,), from the search hints ``hints`` of ``Z[0]``."""
    H = U.shape[0]
    for k in range(H):
        out[KIND_ACCEL] = max(out[KIND_ACCEL], U[k, 0] - prm[P_ACCEL_MAX], -prm[P_BRAKE_MAX] - U[k, 0])
        out[KIND_STEER] = max(out[KIND_STEER], abs(U[k, 1]) - prm[P_STEER_MAX])
    off = prm[P_OFFSET]
    need = prm[P_HALF_WIDTH] + prm[P_ROAD_MARGIN]
    for k in range(1, H + 1):
        out[KIND_SPEED] = max(out[KIND_SPEED], Z[k, 2] - prm[P_SPEED_MAX], -Z[k, 2])
        c = math.cos(Z[k, 3])
        s = math.sin(Z[k, 3])
        for ci in range(2):
            side = 1.0 if ci == 0 else -1.0
            cx = Z[k, 0] + side * off * c
            cy = Z[k, 1] + side * off * s
            for j in range(obs_ab.shape[0]):
                rx = cx - obs_xy[j, k, 0]
                ry = cy - obs_xy[j, k, 1]
                lon = rx * obs_cs[j, k, 0] + ry * obs_cs[j, k, 1]
                lat = -rx * obs_cs[j, k, 1] + ry * obs_cs[j, k, 0]
                g = 1.0 - (lon / obs_ab[j, 0]) ** 2 - (lat / obs_ab[j, 1]) ** 2
                out[KIND_OBSTACLE] = max(out[KIND_OBSTACLE], g)
            if left.shape[0] >= 2:
                out[KIND_ROAD] = max(out[KIND_ROAD], _edge_value(cx, cy, left, -1.0, 1 + ci, hints, need))
            if right.shape[0] >= 2:
                out[KIND_ROAD] = max(out[KIND_ROAD], _edge_value(cx, cy, right, 1.0, 3 + ci, hints, need))


@numba.njit(cache=True, inline="always")
def _edge_value(cx: float, cy: float, poly: np.ndarray, road_side: float, h: int, hints: np.ndarray,
                need: float) -> float:
    """The road-edge constraint value of one ego circle and one edge, from search hint ``hints[h]``."""
    _, _, bd2, _, bi = nearest_on_polyline(cx, cy, poly, hints[h])
    hints[h] = bi
    ex = poly[bi + 1, 0] - poly[bi, 0]
    ey = poly[bi + 1, 1] - poly[bi, 1]
    cross = ex * (cy - poly[bi, 1]) - ey * (cx - poly[bi, 0])
    sgn = 1.0 if road_side * cross >= 0.0 else -1.0
    return need - sgn * math.sqrt(bd2)


@numba.njit(cache=True, inline="always")
def segment_sqdist(px: float, py: float, poly: np.ndarray, i: int, n: int) -> tuple[float, float]:
    """Squared distance of (px, py) to segment ``i`` of the ``n`` segments of ``poly`` (the first extended before
    its start, the last past its end), and the cross product of the segment and the point (its sign: the side)."""
    dx = poly[i + 1, 0] - poly[i, 0]
    dy = poly[i + 1, 1] - poly[i, 1]
    rx = px - poly[i, 0]
    ry = py - poly[i, 1]
    t = (rx * dx + ry * dy) / (dx * dx + dy * dy)
    if i > 0:
        t = max(t, 0.0)
    if i < n - 1:
        t = min(t, 1.0)
    ex = rx - t * dx
    ey = ry - t * dy
    return ex * ex + ey * ey, dx * ry - dy * rx


@numba.njit(cache=True)
def edge_clearance_violation(z: np.ndarray, offset: float, need: float, left: np.ndarray,
                             right: np.ndarray) -> float:
    """Largest ``need - signed distance`` of the two ego circles of state ``z`` to the road edges [m] (above 0: a
    circle's side is over an edge); each edge's nearest segment is searched over the whole polyline (its end
    segments extended), as :func:`hctrl_sumo.planning.problem.polyline_signed_distance` does. ``-inf`` without
    edges."""
    out = -np.inf
    c = math.cos(z[3])
    s = math.sin(z[3])
    for ci in range(2):
        sign = 1.0 if ci == 0 else -1.0
        px = z[0] + sign * offset * c
        py = z[1] + sign * offset * s
        for b in range(2):
            poly = left if b == 0 else right
            side = -1.0 if b == 0 else 1.0
            n = poly.shape[0] - 1
            if n < 1:
                continue
            best = np.inf
            best_cross = 0.0
            for i in range(n):
                d2, cross = segment_sqdist(px, py, poly, i, n)
                if d2 < best:
                    best = d2
                    best_cross = cross
            sd = math.sqrt(best) * (1.0 if side * best_cross >= 0.0 else -1.0)
            out = max(out, need - sd)
    return out


@numba.njit(cache=True)
def pursuit_guess(z0: np.ndarray, prm: np.ndarray, path: np.ndarray, H: int, lookahead_time: float,
                  lookahead_min: float, v_target: float, speed_gain: float) -> np.ndarray:
    """A cold-start guess (H, 2): pure pursuit of the path (look-ahead ``max(lookahead_min, lookahead_time*v)`` m
    from the rear axle) and a proportional speed controller towards ``v_target`` (gain ``speed_gain`` 1/s)."""
    U = np.zeros((H, 2))
    Z = np.empty((H + 1, NX))
    _pursuit(z0, prm, path, lookahead_time, lookahead_min, v_target, speed_gain, U, Z)
    return U


@numba.njit(cache=True, _nrt=False)
def _pursuit(z0: np.ndarray, prm: np.ndarray, path: np.ndarray, lookahead_time: float, lookahead_min: float,
             v_target: float, speed_gain: float, U: np.ndarray, Z: np.ndarray) -> None:
    """:func:`pursuit_guess`'s loop: the controls into ``U`` (H, 2), their states into ``Z`` (H+1, 6)."""
    H = U.shape[0]
    for i in range(NX):
        Z[0, i] = z0[i]
    L = prm[P_WHEELBASE]
    lr = prm[P_LR]
    hint = nearest_segment(z0[0], z0[1], path)
    n = path.shape[0] - 1
    for k in range(H):
        rx = Z[k, 0] - lr * math.cos(Z[k, 3])
        ry = Z[k, 1] - lr * math.sin(Z[k, 3])
        _, _, _, _, hint = nearest_on_polyline(Z[k, 0], Z[k, 1], path, hint)
        ld = max(lookahead_min, lookahead_time * Z[k, 2])
        # walk along the window from the nearest segment to the first vertex beyond the look-ahead circle
        j = hint + 1
        while j < n and (path[j, 0] - rx) ** 2 + (path[j, 1] - ry) ** 2 < ld * ld:
            j += 1
        tx = path[j, 0] - rx
        ty = path[j, 1] - ry
        alpha = math.atan2(ty, tx) - Z[k, 3]
        dist = math.sqrt(tx * tx + ty * ty)
        U[k, 1] = math.atan2(2.0 * L * math.sin(alpha), max(dist, 1e-3))
        U[k, 0] = speed_gain * (v_target - Z[k, 2])
        _clip_control(U, k, prm)
        _dyn(Z, U, k, prm)


@numba.njit(cache=True, _nrt=False)
def trial(z0: np.ndarray, Z: np.ndarray, U: np.ndarray, K: np.ndarray, kff: np.ndarray, alpha: float,
          prm: np.ndarray, path: np.ndarray, obs: np.ndarray, counts: np.ndarray, left: np.ndarray,
          right: np.ndarray, start: np.ndarray, J: float, need: float, Zn: np.ndarray, Un: np.ndarray,
          hints: np.ndarray, unused2: np.ndarray, unused3: np.ndarray) -> tuple[float, float, bool]:
    """One forward pass of step ``alpha`` from (Z, U) with gains K, kff into (Zn, Un), costed as it goes, the
    terms added in :func:`trajectory_cost`'s order. Every term is non-negative, so the sum so far only grows:
    once it leaves no decrease of more than ``need`` below ``J``, the step cannot be accepted and the pass stops.
    ``unused2`` (1, 6) and ``unused3`` (1, 6, 6) stand for the derivatives, which are not taken.
    Returns (objective, barrier, whether the pass went to the end); the costs are whole only then."""
    H = U.shape[0]
    for i in range(5):
        hints[i] = start[i]
    jt = 0.0
    jb = 0.0
    for i in range(NX):
        Zn[0, i] = z0[i]
    for k in range(H + 1):
        if k > 0:
            t, b = state_cost(Zn, k, prm, path, obs, counts, left, right, False, unused2, unused3, hints, False,
                              unused2[0])
            jt += t
            jb += b
        if k < H:
            for i in range(NU):
                acc = U[k, i] + alpha * kff[k, i]
                for j in range(NX):
                    acc += K[k, i, j] * (Zn[k, j] - Z[k, j])
                Un[k, i] = acc
            _clip_control(Un, k, prm)
            t, b = control_cost(Zn, Un, k, prm, False, unused2, unused3, unused2, unused3, unused3)
            jt += t
            jb += b
        p = jt + jb
        if p >= J or J - p <= need:
            return jt, jb, False
        if k < H:
            _dyn(Zn, Un, k, prm)
    return jt, jb, True


@numba.njit(cache=True)
def best_guess(z0: np.ndarray, warm: np.ndarray, has_warm: bool, prm: np.ndarray, path: np.ndarray,
               obs_xy: np.ndarray, obs_cs: np.ndarray, obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray,
               lookahead_time: float, lookahead_min: float, speed_gain: float) -> tuple[np.ndarray, bool]:
    """The best start among ``warm`` (when ``has_warm``) and pursuit guesses towards v_ref, a gentle stop and a
    full-braking stop: the cheapest (barriers included) of those that break no constraint, else the cheapest.
    Once a start that breaks no constraint is found, the others' costs are summed only while they can still be
    lower (every term is non-negative). Returns the controls (clipped to the limits) and whether they break no
    constraint."""
    H = warm.shape[0]
    obs, counts = pack_obstacles(obs_xy, obs_cs, obs_ab, prm[P_Q2_OBS], z0, prm)
    start = np.zeros(5, dtype=np.int64)
    start_hints(z0, prm, path, left, right, start)
    stops = stop_guesses(z0, prm, path, H, lookahead_time, lookahead_min, speed_gain)
    return best_of(z0, warm, has_warm, prm, path, obs, counts, start, left, right, lookahead_time, lookahead_min,
                   speed_gain, stops[0], stops[1], stops[2], stops[3])


@numba.njit(cache=True)
def stop_guesses(z0: np.ndarray, prm: np.ndarray, path: np.ndarray, H: int, lookahead_time: float,
                 lookahead_min: float, speed_gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The two stopping guesses of :func:`best_guess` (a gentle stop, a stop at full braking) with their states:
    (U, Z) of each. They depend on the vehicle and the start only, not on a member's reference or weights."""
    U2 = np.zeros((H, 2))
    Z2 = np.empty((H + 1, NX))
    _pursuit(z0, prm, path, lookahead_time, lookahead_min, 0.0, speed_gain, U2, Z2)
    U3 = np.zeros((H, 2))
    Z3 = np.empty((H + 1, NX))
    _pursuit(z0, prm, path, lookahead_time, lookahead_min, 0.0, 1e3, U3, Z3)
    return U2, Z2, U3, Z3


@numba.njit(cache=True)
def best_of(z0: np.ndarray, warm: np.ndarray, has_warm: bool, prm: np.ndarray, path: np.ndarray, obs: np.ndarray,
            counts: np.ndarray, start: np.ndarray, left: np.ndarray, right: np.ndarray, lookahead_time: float,
            lookahead_min: float, speed_gain: float, U2: np.ndarray, Z2: np.ndarray, U3: np.ndarray,
            Z3: np.ndarray) -> tuple[np.ndarray, bool]:
    """:func:`best_guess` on the shared :func:`pack_obstacles` table, search hints and :func:`stop_guesses`;
    returns a copy of the chosen controls."""
    H = warm.shape[0]
    Z = np.empty((H + 1, NX))
    worst = np.empty(5)
    hints = np.empty(5, dtype=np.int64)
    d1 = np.zeros((1, NX))
    d11 = np.zeros((1, NX, NX))
    best = warm
    best_cost = 1e300
    best_feasible = False
    for c in range(4):
        if c == 0:
            if not has_warm:
                continue
            U = warm.copy()
            rollout(z0, U, prm, Z)
            Zc = Z
        elif c == 1:
            U = np.zeros((H, 2))
            _pursuit(z0, prm, path, lookahead_time, lookahead_min, prm[P_VREF], speed_gain, U, Z)
            Zc = Z
        elif c == 2:
            U = U2
            Zc = Z2
        else:
            U = U3
            Zc = Z3
        worst[:] = -1e300
        for k in range(H):
            worst[KIND_ACCEL] = max(worst[KIND_ACCEL], U[k, 0] - prm[P_ACCEL_MAX], -prm[P_BRAKE_MAX] - U[k, 0])
            worst[KIND_STEER] = max(worst[KIND_STEER], abs(U[k, 1]) - prm[P_STEER_MAX])
        hints[:] = start
        jt, jb, whole = _cost_pass(Zc, U, prm, path, obs, counts, left, right, hints, True, worst, d1, d11,
                                   best_cost if best_feasible else np.inf)
        if not whole:
            continue
        feasible = np.max(worst) <= 0.0
        if (feasible and not best_feasible) or (feasible == best_feasible and jt + jb < best_cost):
            best_cost = jt + jb
            best = U
            best_feasible = feasible
    return best.copy(), best_feasible


@numba.njit(cache=True, _nrt=False)
def _derivatives(Z: np.ndarray, U: np.ndarray, prm: np.ndarray, path: np.ndarray, obs: np.ndarray,
                 counts: np.ndarray, left: np.ndarray, right: np.ndarray, start: np.ndarray, hints: np.ndarray,
                 lx: np.ndarray, lxx: np.ndarray, lu: np.ndarray, luu: np.ndarray, lux: np.ndarray, A: np.ndarray,
                 B: np.ndarray, out4: np.ndarray, fx: np.ndarray, fu: np.ndarray, unused: np.ndarray) -> None:
    """The cost's gradients and Hessians (``lx``, ``lxx``, ``lu``, ``luu``, ``lux``) and the dynamics' Jacobians
    (the ``fx``, ``fu`` blocks of ``A``, ``B``) along (Z, U), from the search hints ``start``."""
    H = U.shape[0]
    lx[:, :] = 0.0
    lxx[:, :, :] = 0.0
    lu[:, :] = 0.0
    luu[:, :, :] = 0.0
    lux[:, :, :] = 0.0
    for i in range(5):
        hints[i] = start[i]
    for k in range(H + 1):
        if k > 0:
            state_cost(Z, k, prm, path, obs, counts, left, right, True, lx, lxx, hints, False, unused)
        if k < H:
            control_cost(Z, U, k, prm, True, lx, lxx, lu, luu, lux)
            advance_jac(Z[k, 0], Z[k, 1], Z[k, 2], Z[k, 3], U[k, 0], U[k, 1], prm[P_WHEELBASE],
                        prm[P_LR], prm[P_DT], out4, fx, fu)
            # A = [[fx, 0], [0, 0]], B = [[fu], [I]]: their other entries stay as allocated
            for i in range(4):
                for j in range(4):
                    A[k, i, j] = fx[i, j]
                B[k, i, 0] = fu[i, 0]
                B[k, i, 1] = fu[i, 1]


@numba.njit(cache=True, _nrt=False)
def _backward(lx: np.ndarray, lxx: np.ndarray, lu: np.ndarray, luu: np.ndarray, lux: np.ndarray, A: np.ndarray,
              B: np.ndarray, mu: float, K: np.ndarray, kff: np.ndarray, Vx: np.ndarray, Vxx: np.ndarray,
              Qx: np.ndarray, Qu: np.ndarray, Qxx: np.ndarray, Quu: np.ndarray, Qux: np.ndarray, VA: np.ndarray,
              VB: np.ndarray) -> tuple[bool, float, float]:
    """The backward pass: gains ``K``, ``kff`` at regularisation ``mu``; returns (Q_uu positive definite at every
    step, dV1, dV2), the expected decrease's linear and quadratic parts."""
    H = K.shape[0]
    for i in range(NX):
        Vx[i] = lx[H, i]
        for j in range(NX):
            Vxx[i, j] = lxx[H, i, j]
    dV1 = 0.0
    dV2 = 0.0
    ok = True
    for k in range(H - 1, -1, -1):
        # A = [[fx, 0], [0, 0]] (the next state's previous control is the control): the products below leave
        # out its zero blocks, which would only add zeros; B = [[fu], [I]] is used whole.
        for i in range(NX):
            for j in range(4):
                acc = 0.0
                for m in range(4):
                    acc += Vxx[i, m] * A[k, m, j]
                VA[i, j] = acc
            for j in range(NU):
                acc = 0.0
                for m in range(NX):
                    acc += Vxx[i, m] * B[k, m, j]
                VB[i, j] = acc
        for i in range(NX):
            acc = lx[k, i]
            if i < 4:
                for m in range(4):
                    acc += A[k, m, i] * Vx[m]
            Qx[i] = acc
            for j in range(NX):
                acc = lxx[k, i, j]
                if i < 4 and j < 4:
                    for m in range(4):
                        acc += A[k, m, i] * VA[m, j]
                Qxx[i, j] = acc
        for i in range(NU):
            acc = lu[k, i]
            for m in range(NX):
                acc += B[k, m, i] * Vx[m]
            Qu[i] = acc
            for j in range(NU):
                acc = luu[k, i, j]
                for m in range(NX):
                    acc += B[k, m, i] * VB[m, j]
                Quu[i, j] = acc
            for j in range(NX):
                acc = lux[k, i, j]
                if j < 4:
                    for m in range(NX):
                        acc += B[k, m, i] * VA[m, j]
                Qux[i, j] = acc
        r00 = Quu[0, 0] + mu
        r11 = Quu[1, 1] + mu
        r01 = 0.5 * (Quu[0, 1] + Quu[1, 0])
        det = r00 * r11 - r01 * r01
        if r00 <= 0.0 or det <= 0.0 or not math.isfinite(det):
            ok = False
            break
        i00 = r11 / det
        i11 = r00 / det
        i01 = -r01 / det
        kff[k, 0] = -(i00 * Qu[0] + i01 * Qu[1])
        kff[k, 1] = -(i01 * Qu[0] + i11 * Qu[1])
        for j in range(NX):
            K[k, 0, j] = -(i00 * Qux[0, j] + i01 * Qux[1, j])
            K[k, 1, j] = -(i01 * Qux[0, j] + i11 * Qux[1, j])
        k0 = kff[k, 0]
        k1 = kff[k, 1]
        dV1 += k0 * Qu[0] + k1 * Qu[1]
        dV2 += 0.5 * (k0 * (Quu[0, 0] * k0 + Quu[0, 1] * k1) + k1 * (Quu[1, 0] * k0 + Quu[1, 1] * k1))
        # V_x = Q_x + K^T Quu k + K^T Q_u + Q_ux^T k
        qk0 = Quu[0, 0] * k0 + Quu[0, 1] * k1
        qk1 = Quu[1, 0] * k0 + Quu[1, 1] * k1
        for i in range(NX):
            Vx[i] = (Qx[i] + K[k, 0, i] * (qk0 + Qu[0]) + K[k, 1, i] * (qk1 + Qu[1])
                     + Qux[0, i] * k0 + Qux[1, i] * k1)
        for i in range(NX):
            for j in range(i, NX):
                kq0 = K[k, 0, i] * Quu[0, 0] + K[k, 1, i] * Quu[1, 0]
                kq1 = K[k, 0, i] * Quu[0, 1] + K[k, 1, i] * Quu[1, 1]
                val = (Qxx[i, j] + kq0 * K[k, 0, j] + kq1 * K[k, 1, j]
                       + K[k, 0, i] * Qux[0, j] + K[k, 1, i] * Qux[1, j]
                       + Qux[0, i] * K[k, 0, j] + Qux[1, i] * K[k, 1, j])
                Vxx[i, j] = val
                Vxx[j, i] = val
    return ok, dV1, dV2


@numba.njit(cache=True)
def solve(z0: np.ndarray, U_init: np.ndarray, prm: np.ndarray, path: np.ndarray, obs: np.ndarray,
          counts: np.ndarray, start: np.ndarray, left: np.ndarray, right: np.ndarray, max_iter: int, tol: float,
          mu_init: float, mu_min: float, mu_max: float, mu_factor: float, ls_steps: int):
    """CILQR from the controls ``U_init`` (H, 2), on the :func:`pack_obstacles` table ``obs``, ``counts`` and the
    search hints ``start`` of ``z0`` (:func:`start_hints`): what every solve from ``z0`` with the same obstacle
    steepness shares. Returns (Z (H+1, 6), U (H, 2), objective, barrier cost, iterations, status) with status
    one of the ``STATUS_*`` codes."""
    H = U_init.shape[0]
    U = U_init.copy()
    Z = np.empty((H + 1, NX))
    rollout(z0, U, prm, Z)
    unused = np.empty(5)
    jt, jb = trajectory_cost(Z, U, prm, path, obs, counts, left, right, start, False, unused)
    J = jt + jb
    if not math.isfinite(J):
        return Z, U, jt, jb, 0, STATUS_NONFINITE
    A = np.zeros((H, NX, NX))
    B = np.zeros((H, NX, NU))
    for k in range(H):
        B[k, 4, 0] = 1.0
        B[k, 5, 1] = 1.0
    lx = np.zeros((H + 1, NX))
    lxx = np.zeros((H + 1, NX, NX))
    lu = np.zeros((H, NU))
    luu = np.zeros((H, NU, NU))
    lux = np.zeros((H, NU, NX))
    K = np.zeros((H, NU, NX))
    kff = np.zeros((H, NU))
    Zn = np.empty_like(Z)
    Un = np.empty_like(U)
    unused2 = np.zeros((1, NX))
    unused3 = np.zeros((1, NX, NX))
    hints = np.zeros(5, dtype=np.int64)
    out4 = np.zeros(4)
    fx = np.zeros((4, 4))
    fu = np.zeros((4, 2))
    Vx = np.zeros(NX)
    Vxx = np.zeros((NX, NX))
    Qx = np.zeros(NX)
    Qu = np.zeros(NU)
    Qxx = np.zeros((NX, NX))
    Quu = np.zeros((NU, NU))
    Qux = np.zeros((NU, NX))
    VA = np.zeros((NX, NX))
    VB = np.zeros((NX, NU))
    mu = mu_init
    status = STATUS_ITERATION_LIMIT
    it = 0
    need_derivs = True
    while it < max_iter:
        it += 1
        if need_derivs:
            _derivatives(Z, U, prm, path, obs, counts, left, right, start, hints, lx, lxx, lu, luu, lux, A, B,
                         out4, fx, fu, unused)
            need_derivs = False
        ok, dV1, dV2 = _backward(lx, lxx, lu, luu, lux, A, B, mu, K, kff, Vx, Vxx, Qx, Qu, Qxx, Quu, Qux, VA, VB)
        if not ok:
            mu = max(mu * mu_factor, mu_min)
            if mu > mu_max:
                status = STATUS_STALLED
                break
            continue
        if -dV1 < tol * max(abs(J), 1.0):
            status = STATUS_CONVERGED
            break
        # forward pass with a backtracking line search
        alpha = 1.0
        accepted = False
        for _ in range(ls_steps):
            expected = -(alpha * dV1 + alpha * alpha * dV2)
            nt, nb, whole = trial(z0, Z, U, K, kff, alpha, prm, path, obs, counts, left, right, start, J,
                                  1e-4 * expected, Zn, Un, hints, unused2, unused3)
            Jn = nt + nb
            if whole and math.isfinite(Jn) and Jn < J and (J - Jn) > 1e-4 * expected:
                accepted = True
                break
            alpha *= 0.5
        if accepted:
            improvement = J - Jn
            Z[:, :] = Zn
            U[:, :] = Un
            J = Jn
            jt = nt
            jb = nb
            need_derivs = True
            mu = max(mu / mu_factor, mu_min)
            if improvement < tol * max(abs(J), 1.0):
                status = STATUS_CONVERGED
                break
        else:
            mu = max(mu * mu_factor, mu_min)
            if mu > mu_max:
                status = STATUS_STALLED
                break
    return Z, U, jt, jb, it, status


@numba.njit(cache=True)
def solve_escalated(z0: np.ndarray, first: np.ndarray, prm: np.ndarray, scale: np.ndarray, scale_index: np.ndarray,
                    path: np.ndarray, obs: np.ndarray, counts: np.ndarray, start: np.ndarray, obs_xy: np.ndarray,
                    obs_cs: np.ndarray, obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray, max_iter: int,
                    tol: float, mu_init: float, mu_min: float, mu_max: float, mu_factor: float, ls_steps: int,
                    escalations: int, escalation: float, decay: float, max_scale: float):
    """CILQR from ``first`` (H, 2) with soft barriers escalated where the plan still breaks a constraint.

    The barrier scales ``q1`` (at ``prm[scale_index]``) are multiplied by ``scale`` (one per ``KIND_*``,
    updated in place). When the converged plan still breaks a constraint somewhere along the horizon, the scale
    of each broken kind is multiplied by ``escalation`` (kept for the next replans, at most ``max_scale``) and the
    solve goes on from that plan, at most ``escalations`` times; a solve that needed none lets the scales decay
    back by ``decay`` (not below 1). If the plan still breaks a constraint while ``first`` did not, ``first`` is
    returned instead (a feasible plan is preferred to a cheaper infeasible one). ``obs``, ``counts`` and
    ``start`` are :func:`pack_obstacles` and :func:`start_hints` of ``z0``.

    Returns (Z (H+1, 6), U (H, 2), objective, iterations, status)."""
    kinds = scale_index.shape[0]
    prm = prm.copy()
    for i in range(kinds):
        prm[scale_index[i]] *= scale[i]
    H = first.shape[0]
    U = first
    total = 0
    escalated = False
    worst = np.zeros(kinds)
    status = STATUS_ITERATION_LIMIT
    Z = np.empty((H + 1, NX))
    jt = 0.0
    for round_ in range(escalations + 1):
        Z, U, jt, _, it, status = solve(z0, U, prm, path, obs, counts, start, left, right, max_iter, tol,
                                        mu_init, mu_min, mu_max, mu_factor, ls_steps)
        total += it
        if status == STATUS_NONFINITE:
            break
        worst = max_constraints(Z, U, prm, obs_xy, obs_cs, obs_ab, left, right, path)
        if not np.any(worst > 0.0) or round_ == escalations:
            break
        escalated = True
        for i in range(kinds):
            if worst[i] > 0.0:
                prm[scale_index[i]] *= escalation
                scale[i] = min(scale[i] * escalation, max_scale)
    if not escalated:
        for i in range(kinds):
            scale[i] = max(scale[i] * decay, 1.0)
    if status != STATUS_NONFINITE and np.any(worst > 0.0):
        Zf = np.empty_like(Z)
        rollout(z0, first, prm, Zf)
        if not np.any(max_constraints(Zf, first, prm, obs_xy, obs_cs, obs_ab, left, right, path) > 0.0):
            Z, U = Zf, first
            jt = total_cost(Z, U, prm, path, obs_xy, obs_cs, obs_ab, left, right)[0]
    return Z, U, jt, total, status


@numba.njit(cache=True, nogil=True)
def member_inputs(z0: np.ndarray, prm0: np.ndarray, path: np.ndarray, obs_xy: np.ndarray, obs_cs: np.ndarray,
                  obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray, H: int, lookahead_time: float,
                  lookahead_min: float, speed_gain: float):
    """What every member of a group planning from ``z0`` shares (members share the vehicle and the obstacles'
    steepness; ``prm0`` is any member's parameters): the :func:`pack_obstacles` table and counts, the search
    hints of :func:`start_hints` and the :func:`stop_guesses` (U2, Z2, U3, Z3)."""
    obs, counts = pack_obstacles(obs_xy, obs_cs, obs_ab, prm0[P_Q2_OBS], z0, prm0)
    start = np.zeros(5, dtype=np.int64)
    start_hints(z0, prm0, path, left, right, start)
    U2, Z2, U3, Z3 = stop_guesses(z0, prm0, path, H, lookahead_time, lookahead_min, speed_gain)
    return obs, counts, start, U2, Z2, U3, Z3


@numba.njit(cache=True, nogil=True)
def solve_members(which: np.ndarray, z0: np.ndarray, warm: np.ndarray, has_warm: bool, prms: np.ndarray,
                  scales: np.ndarray, scale_index: np.ndarray, path: np.ndarray, obs: np.ndarray,
                  counts: np.ndarray, start: np.ndarray, U2: np.ndarray, Z2: np.ndarray, U3: np.ndarray,
                  Z3: np.ndarray, obs_xy: np.ndarray, obs_cs: np.ndarray, obs_ab: np.ndarray, left: np.ndarray,
                  right: np.ndarray, lookahead_time: float, lookahead_min: float, speed_gain: float, max_iter: int,
                  tol: float, mu_init: float, mu_min: float, mu_max: float, mu_factor: float, ls_steps: int,
                  escalations: int, escalation: float, decay: float, max_scale: float, obs_boxes: np.ndarray,
                  ego_length: float, ego_width: float, tolerance: float, Zs: np.ndarray, Us: np.ndarray,
                  costs: np.ndarray, iterations: np.ndarray, statuses: np.ndarray, codes: np.ndarray) -> None:
    """Members ``which`` of a group planning from one state, in one call, on the group's :func:`member_inputs`
    (``obs`` ... ``Z3``): member ``m`` (parameters ``prms[m]``, barrier scales ``scales[m]``, updated in place)
    starts from :func:`best_of` of ``warm`` and solves with :func:`solve_escalated`, as
    :meth:`hctrl_sumo.planning.cilqr.CilqrController.act` does. ``scale_index`` holds the parameter index of each
    barrier kind's scale. Row ``m`` of the outputs receives the member's states (H+1, 6), controls (H, 2),
    objective, iterations, status and :func:`first_step_code` (the ego's box (``ego_length``, ``ego_width``)
    against ``obs_boxes`` (M, 5), the road edges beyond ``tolerance``); other rows are left as they are, so that
    calls on disjoint ``which`` may run side by side (the GIL is released)."""
    for i in range(which.shape[0]):
        m = which[i]
        Z, U, jt, total, status, code = _plan_member(
            z0, warm, has_warm, prms[m], scales[m], scale_index, path, obs, counts, start, U2, Z2, U3, Z3, obs_xy,
            obs_cs, obs_ab, left, right, lookahead_time, lookahead_min, speed_gain, max_iter, tol, mu_init, mu_min,
            mu_max, mu_factor, ls_steps, escalations, escalation, decay, max_scale, obs_boxes, ego_length,
            ego_width, tolerance)
        Zs[m] = Z
        Us[m] = U
        costs[m] = jt
        iterations[m] = total
        statuses[m] = status
        codes[m] = code


@numba.njit(cache=True, nogil=True)
def plan_one(z0: np.ndarray, warm: np.ndarray, has_warm: bool, prm: np.ndarray, scale: np.ndarray,
             scale_index: np.ndarray, path: np.ndarray, obs_xy: np.ndarray, obs_cs: np.ndarray, obs_ab: np.ndarray,
             left: np.ndarray, right: np.ndarray, lookahead_time: float, lookahead_min: float, speed_gain: float,
             max_iter: int, tol: float, mu_init: float, mu_min: float, mu_max: float, mu_factor: float,
             ls_steps: int, escalations: int, escalation: float, decay: float, max_scale: float,
             obs_boxes: np.ndarray, ego_length: float, ego_width: float, tolerance: float):
    """One controller's replan from ``z0`` in one call: what :func:`solve_members` does for one member (its
    :func:`member_inputs`, the start :func:`best_of` ``warm``, :func:`solve_escalated` with the barrier scales
    ``scale`` updated in place, :func:`first_step_code`). Returns (Z (H+1, 6), U (H, 2), objective, iterations,
    status, first-step code)."""
    obs, counts, start, U2, Z2, U3, Z3 = member_inputs(z0, prm, path, obs_xy, obs_cs, obs_ab, left, right,
                                                       warm.shape[0], lookahead_time, lookahead_min, speed_gain)
    return _plan_member(z0, warm, has_warm, prm, scale, scale_index, path, obs, counts, start, U2, Z2, U3, Z3,
                        obs_xy, obs_cs, obs_ab, left, right, lookahead_time, lookahead_min, speed_gain, max_iter,
                        tol, mu_init, mu_min, mu_max, mu_factor, ls_steps, escalations, escalation, decay,
                        max_scale, obs_boxes, ego_length, ego_width, tolerance)


@numba.njit(cache=True, nogil=True)
def _plan_member(z0: np.ndarray, warm: np.ndarray, has_warm: bool, prm: np.ndarray, scale: np.ndarray,
                 scale_index: np.ndarray, path: np.ndarray, obs: np.ndarray, counts: np.ndarray, start: np.ndarray,
                 U2: np.ndarray, Z2: np.ndarray, U3: np.ndarray, Z3: np.ndarray, obs_xy: np.ndarray,
                 obs_cs: np.ndarray, obs_ab: np.ndarray, left: np.ndarray, right: np.ndarray,
                 lookahead_time: float, lookahead_min: float, speed_gain: float, max_iter: int, tol: float,
                 mu_init: float, mu_min: float, mu_max: float, mu_factor: float, ls_steps: int, escalations: int,
                 escalation: float, decay: float, max_scale: float, obs_boxes: np.ndarray, ego_length: float,
                 ego_width: float, tolerance: float):
    first, _ = best_of(z0, warm, has_warm, prm, path, obs, counts, start, left, right, lookahead_time,
                       lookahead_min, speed_gain, U2, Z2, U3, Z3)
    Z, U, jt, total, status = solve_escalated(z0, first, prm, scale, scale_index, path, obs, counts, start, obs_xy,
                                              obs_cs, obs_ab, left, right, max_iter, tol, mu_init, mu_min, mu_max,
                                              mu_factor, ls_steps, escalations, escalation, decay, max_scale)
    code = first_step_code(Z, obs_boxes, ego_length, ego_width, prm[P_OFFSET], prm[P_HALF_WIDTH], left, right,
                           tolerance)
    return Z, U, jt, total, status, code


FIRST_STEP_OK, FIRST_STEP_OBSTACLE, FIRST_STEP_ROAD = 0, 1, 2


@numba.njit(cache=True)
def first_step_code(Z: np.ndarray, obs_boxes: np.ndarray, ego_length: float, ego_width: float, offset: float,
                    half_width: float, left: np.ndarray, right: np.ndarray, tolerance: float) -> int:
    """What :func:`hctrl_sumo.planning.cilqr.first_step_failure` finds in the plan ``Z`` (H+1, >= 4): the ego's
    body at step 1 overlapping one of ``obs_boxes`` (``FIRST_STEP_OBSTACLE``), else an ego circle's side beyond
    a road edge by more than ``tolerance`` (``FIRST_STEP_ROAD``), else ``FIRST_STEP_OK``."""
    if obs_boxes.shape[0]:
        ego = np.array([Z[1, 0], Z[1, 1], Z[1, 3], ego_length, ego_width])
        for j in range(obs_boxes.shape[0]):
            if overlap(ego, obs_boxes[j]):
                return FIRST_STEP_OBSTACLE
    if edge_clearance_violation(Z[1], offset, half_width, left, right) > tolerance:
        return FIRST_STEP_ROAD
    return FIRST_STEP_OK
