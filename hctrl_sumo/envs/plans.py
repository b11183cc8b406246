"""What each controller of the bank would do next: every member plans from the current state, and a few numbers
of each plan go into the coordinator's observation (``[observation] plans = true``).

Per plan (:data:`PLAN_FEATURES`, each scaled to about [-1, 1]):

- ``clearance``: the smallest gap over the horizon between the ego's two covering circles and the obstacles'
  discs (each obstacle's box as a row of discs, predicted as the planners predict it) [m], clipped to
  [-:data:`CLEARANCE_SCALE`, :data:`CLEARANCE_SCALE`] and divided by it;
- ``ttc``: the plan's predicted time to collision, the first planned step at which that gap closes, as a share of
  the horizon (1: none within it);
- ``road_margin``: the smallest distance over the horizon from the ego's side to a road edge [m] (negative:
  beyond it), clipped to [-:data:`ROAD_SCALE`, :data:`ROAD_SCALE`] and divided by it;
- ``failed``: 1 when the plan breaks a physical constraint at its first step (choosing it ends the episode);
- ``progress``: route distance the plan covers over the horizon, as a share of the fastest member's reference
  speed (members without one, SUMO's driver, left out) times the horizon.

The env keeps the plans (:class:`BankPlans`) so that the chosen controller's plan drives its first sub-step
instead of being solved again.

The same plans make the env's action mask (``[action] mask``, :func:`feasible`; ``env.action_masks()``, the
convention of sb3-contrib's maskable algorithms, and ``info["action_mask"]``): the controllers a coordinator may
choose without ending the episode by its own choice.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hctrl_sumo.planning.bank import ControllerBank
from hctrl_sumo.planning.ilqr_kernels import segment_sqdist
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.problem import obstacle_discs
from hctrl_sumo.planning.scene import ControlOutput, Scene

PLAN_FEATURES = ("clearance", "ttc", "road_margin", "failed", "progress")
CLEARANCE_SCALE = 10.0
"""Gaps to obstacles beyond this (m) count as this: the observation cares about near misses."""
ROAD_SCALE = 3.0
"""Road margins beyond this (m) count as this."""
MASKS = ("none", "failure", "plan")
"""What an action mask rules out (:func:`feasible`): nothing; plans that fail at their first step (choosing one
ends the episode at once); those and plans that, as planned, close their gap to an obstacle or leave the road
within the horizon."""


def plan_features(outputs: list[ControlOutput], scene: Scene, bank: ControllerBank) -> np.ndarray:
    """The features (:data:`PLAN_FEATURES`) of each member's plan, (n, 5), for plans made from ``scene``.

    :param outputs: member ``k``'s :class:`ControlOutput` at index ``k``, each with its (H+1, 4) plan.
    :param scene: what they planned in (obstacles, their yaw rates, route and road edges).
    :param bank: the bank (horizon, step, vehicle, predictor, reference speeds).
    """
    horizon, dt, vehicle = bank.horizon, bank.dt, bank.vehicle
    plans = np.ascontiguousarray(np.stack([out.plan for out in outputs]), dtype=np.float64)  # (n, H+1, 4)
    steps = plans.shape[1] - 1
    if len(scene.obstacles):
        xy, heading = predict(scene, horizon, dt, bank.spec.solver.predictor)
        discs, centres, _ = obstacle_discs(scene.obstacles, xy, heading)
        radii = np.ascontiguousarray(0.5 * discs[:, 4])
    else:
        centres, radii = np.zeros((0, steps + 1, 2)), np.zeros(0)
    bounds = [np.ascontiguousarray(b, dtype=np.float64) if b is not None and len(b) >= 2 else _NO_BOUND
              for b in (scene.left_bound, scene.right_bound)]
    clearance, closed_at, margin, covered = _plan_geometry(
        plans, vehicle.circle_offset, vehicle.circle_radius, 0.5 * vehicle.width, centres, radii, bounds[0],
        bounds[1], ROAD_SCALE, scene.path.xy, scene.path.s)
    ttc = np.where(closed_at > 0, closed_at, steps) / steps
    fastest = max(max((v for v in bank.spec.v_refs if not math.isnan(v)), default=0.0), 1.0) * steps * dt
    return np.column_stack([
        np.clip(clearance, -CLEARANCE_SCALE, CLEARANCE_SCALE) / CLEARANCE_SCALE,
        ttc,
        np.clip(margin, -ROAD_SCALE, ROAD_SCALE) / ROAD_SCALE,
        np.array([0.0 if out.ok else 1.0 for out in outputs]),
        np.clip(covered / fastest, -1.0, 1.5),
    ])


_NO_BOUND = np.zeros((0, 2))


@numba.njit(cache=True)
def _segment_circles(poly: np.ndarray) -> np.ndarray:
    """Each segment's midpoint and half length (n-1, 3): no point of a segment is farther from its midpoint."""
    out = np.empty((poly.shape[0] - 1, 3))
    for i in range(poly.shape[0] - 1):
        out[i, 0] = 0.5 * (poly[i, 0] + poly[i + 1, 0])
        out[i, 1] = 0.5 * (poly[i, 1] + poly[i + 1, 1])
        out[i, 2] = 0.5 * math.hypot(poly[i + 1, 0] - poly[i, 0], poly[i + 1, 1] - poly[i, 1])
    return out


@numba.njit(cache=True)
def _signed_distance(px: float, py: float, poly: np.ndarray, circles: np.ndarray, side: float,
                     hint: int) -> tuple[float, int]:
    """Signed distance [m] of (px, py) to a road edge whose end segments are extended, positive on the road's
    side (as :func:`hctrl_sumo.planning.problem.polyline_signed_distance`: the nearest segment, the first on a
    tie; ``side`` +1 for a right edge), and that segment. Segment ``hint`` is measured first; an inner segment
    whose :func:`_segment_circles` circle lies farther than the nearest distance so far is then skipped (none of
    its points can be nearer)."""
    n = poly.shape[0] - 1
    bi = min(max(hint, 0), n - 1)
    best, cross = segment_sqdist(px, py, poly, bi, n)
    near = math.sqrt(best) * (1.0 + 1e-9) + 1e-9  # no point of a skipped segment is nearer than this
    for i in range(n):
        if i == bi:
            continue
        if 0 < i < n - 1:
            reach = near + circles[i, 2]
            if (px - circles[i, 0]) ** 2 + (py - circles[i, 1]) ** 2 > reach * reach:
                continue
        d2, c = segment_sqdist(px, py, poly, i, n)
        if d2 < best or (d2 == best and i < bi):
            best = d2
            cross = c
            bi = i
            near = math.sqrt(best) * (1.0 + 1e-9) + 1e-9
    return math.sqrt(best) * (1.0 if side * cross >= 0.0 else -1.0), bi


@numba.njit(cache=True)
def _arc_length(px: float, py: float, xy: np.ndarray, s: np.ndarray) -> float:
    """Arc length [m] of the nearest point of the path (xy, s) to (px, py), end segments extended (as
    :meth:`hctrl_sumo.planning.scene.ReferencePath.project`)."""
    n = xy.shape[0] - 1
    best = np.inf
    out = 0.0
    for i in range(n):
        dx = xy[i + 1, 0] - xy[i, 0]
        dy = xy[i + 1, 1] - xy[i, 1]
        seg2 = dx * dx + dy * dy
        t = ((px - xy[i, 0]) * dx + (py - xy[i, 1]) * dy) / seg2
        if i > 0:
            t = max(t, 0.0)
        if i < n - 1:
            t = min(t, 1.0)
        ex = px - (xy[i, 0] + t * dx)
        ey = py - (xy[i, 1] + t * dy)
        d2 = ex * ex + ey * ey
        if d2 < best:
            best = d2
            out = s[i] + t * math.sqrt(seg2)
    return out


@numba.njit(cache=True)
def _plan_geometry(plans: np.ndarray, offset: float, radius: float, half_width: float, centres: np.ndarray,
                   radii: np.ndarray, left: np.ndarray, right: np.ndarray, road_scale: float, path_xy: np.ndarray,
                   path_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For plans (n, H+1, 4): the smallest gap [m] between the ego's two circles (``offset`` ahead of and behind
    its centre, of ``radius``) and the discs (centres (D, H+1, 2), ``radii`` (D,)) over steps 1..H (inf without
    discs); the first step at which that gap is below 0 (0: none); the smallest distance from the ego's side
    (``half_width`` beside the circles' centres) to a road edge, at most ``road_scale``; and the route distance
    from the first plan's start to each plan's end along the path (path_xy, path_s)."""
    n, steps = plans.shape[0], plans.shape[1] - 1
    clearance = np.full(n, np.inf)
    closed_at = np.zeros(n, dtype=np.int64)
    margin = np.full(n, road_scale)
    covered = np.empty(n)
    start = _arc_length(plans[0, 0, 0], plans[0, 0, 1], path_xy, path_s)
    left_circles = _segment_circles(left) if left.shape[0] >= 2 else np.zeros((0, 3))
    right_circles = _segment_circles(right) if right.shape[0] >= 2 else np.zeros((0, 3))
    hints = np.zeros(4, dtype=np.int64)
    for m in range(n):
        for k in range(1, steps + 1):
            c = math.cos(plans[m, k, 3])
            s = math.sin(plans[m, k, 3])
            gap = np.inf
            for ci in range(2):
                side = 1.0 if ci == 0 else -1.0
                cx = plans[m, k, 0] + side * offset * c
                cy = plans[m, k, 1] + side * offset * s
                for d in range(radii.shape[0]):
                    dx = cx - centres[d, k, 0]
                    dy = cy - centres[d, k, 1]
                    d2 = dx * dx + dy * dy
                    reach = gap + radius + radii[d]
                    if reach > 0.0 and d2 > reach * reach * (1.0 + 1e-9) + 1e-12:
                        continue  # farther than the least gap so far
                    gap = min(gap, math.sqrt(d2) - radius - radii[d])
                if left.shape[0] >= 2:
                    sd, hints[ci] = _signed_distance(cx, cy, left, left_circles, -1.0, hints[ci])
                    margin[m] = min(margin[m], sd - half_width)
                if right.shape[0] >= 2:
                    sd, hints[2 + ci] = _signed_distance(cx, cy, right, right_circles, 1.0, hints[2 + ci])
                    margin[m] = min(margin[m], sd - half_width)
            clearance[m] = min(clearance[m], gap)
            if gap < 0.0 and closed_at[m] == 0:
                closed_at[m] = k
        covered[m] = _arc_length(plans[m, steps, 0], plans[m, steps, 1], path_xy, path_s) - start
    return clearance, closed_at, margin, covered


def feasible(features: np.ndarray, mask: str) -> np.ndarray:
    """Which controllers the mask ``mask`` (:data:`MASKS`) leaves to choose from, given their plans' features.

    A stricter rule that leaves none falls back to the looser one before it (``plan`` to ``failure`` to every
    controller): a mask never leaves the coordinator without a choice.

    :param features: (n, 5) as :func:`plan_features` makes them.
    :param mask: ``none``, ``failure`` or ``plan``.
    :return: (n,) booleans, True where the controller may be chosen.
    :raises ValueError: an unknown mask.
    """
    if mask not in MASKS:
        raise ValueError(f"unknown action mask {mask!r} (expected one of {', '.join(MASKS)})")
    col = {name: features[:, k] for k, name in enumerate(PLAN_FEATURES)}
    allowed = np.ones(len(features), dtype=bool)
    rules = {"failure": col["failed"] == 0.0,
             "plan": (col["failed"] == 0.0) & (col["ttc"] >= 1.0) & (col["road_margin"] >= 0.0)}
    for name in MASKS[1:MASKS.index(mask) + 1]:
        if rules[name].any():
            allowed = rules[name]
    return allowed


class BankPlans:
    """Every member's plan from one state, kept until the coordinator's choice drives its first sub-step.

    :param bank: the controller bank.
    """

    def __init__(self, bank: ControllerBank) -> None:
        self.bank = bank
        self._outputs: list[ControlOutput] | None = None
        self._after: list = []
        self.features = np.zeros((len(bank), len(PLAN_FEATURES)), dtype=np.float32)

    def plan(self, scene: Scene) -> np.ndarray:
        """Let every member plan from ``scene`` (warm-started, none taken as driven) and return their features.

        Looking leaves no trace: each member goes back to what it carried before (its own last plan and barrier
        scales), so that the ego drives exactly as it would without the plans; the one chosen next takes up the
        state its plan left when that plan drives (:meth:`act`)."""
        before = [member.memory() for member in self.bank]
        self._outputs = self.bank.plan_all(scene)
        self._after = [member.memory() for member in self.bank]
        for member, memory in zip(self.bank, before):
            member.recall(memory)
        self.features = plan_features(self._outputs, scene, self.bank).astype(np.float32)
        return self.features

    def act(self, index: int, scene: Scene) -> ControlOutput:
        """Member ``index`` drives from ``scene``: its kept plan when one was made from this state (the first
        sub-step after :meth:`plan`), else a fresh one; either way the bank takes it as driven."""
        outputs, self._outputs = self._outputs, None
        if outputs is None:
            return self.bank.act(index, scene)
        self.bank[index].recall(self._after[index])
        out = outputs[index]
        self.bank.commit(index, out)
        return out
