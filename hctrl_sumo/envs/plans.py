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

import numpy as np

from hctrl_sumo.planning.bank import ControllerBank
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.problem import ego_circles, obstacle_discs, polyline_signed_distance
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
    plans = np.stack([out.plan for out in outputs])  # (n, H+1, 4)
    n, steps = plans.shape[0], plans.shape[1] - 1
    circles = ego_circles(plans[:, 1:].reshape(-1, 4), vehicle.circle_offset).reshape(n, steps, 2, 2)
    gap = np.full((n, steps), math.inf)
    if len(scene.obstacles):
        xy, heading = predict(scene, horizon, dt, bank.spec.solver.predictor)
        discs, centres, _ = obstacle_discs(scene.obstacles, xy, heading)
        at = centres[:, 1:steps + 1].transpose(1, 0, 2)  # (H, D, 2)
        d = np.linalg.norm(circles[:, :, :, None, :] - at[None, :, None], axis=-1)  # (n, H, 2, D)
        gap = (d - vehicle.circle_radius - 0.5 * discs[:, 4]).min(axis=(2, 3))
    clearance = gap.min(axis=1)
    closed = gap < 0.0
    ttc = np.where(closed.any(axis=1), closed.argmax(axis=1) + 1, steps) / steps
    margin = np.full(n, ROAD_SCALE)
    points = circles.reshape(-1, 2)
    for bound, side in ((scene.left_bound, -1.0), (scene.right_bound, 1.0)):
        if bound is not None and len(bound) >= 2:
            sd = polyline_signed_distance(points, np.asarray(bound, dtype=float), side).reshape(n, -1)
            margin = np.minimum(margin, sd.min(axis=1) - 0.5 * vehicle.width)
    start = scene.path.project(plans[0, 0, :2])[0]
    covered = np.array([scene.path.project(p[-1, :2])[0] - start for p in plans])
    fastest = max(max((v for v in bank.spec.v_refs if not math.isnan(v)), default=0.0), 1.0) * steps * dt
    return np.column_stack([
        np.clip(clearance, -CLEARANCE_SCALE, CLEARANCE_SCALE) / CLEARANCE_SCALE,
        ttc,
        np.clip(margin, -ROAD_SCALE, ROAD_SCALE) / ROAD_SCALE,
        np.array([0.0 if out.ok else 1.0 for out in outputs]),
        np.clip(covered / fastest, -1.0, 1.5),
    ])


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
        self._outputs = [self.bank.plan(k, scene) for k in range(len(self.bank))]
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
