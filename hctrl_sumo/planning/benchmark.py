"""Seeded test scenes and the CILQR-versus-IPOPT comparison used by ``bench/cilqr.py`` and the tests.

A scene is a two-lane road (the ego's lane centred on the reference path, the opposite lane 3.5 m to its
left, road edges 1.75 m right of the path and 5.25 m left of it), curved or straight, with obstacles that move
at constant velocity (so the default predictor is exact; on curved roads oncoming cars are therefore parked in
their lane) of four kinds: ``free`` (oncoming and parked cars
only), ``following`` (a slower car ahead in the ego's lane), ``crossing`` (cars crossing the road ahead), and
``stopped`` (a stopped car ahead in the ego's lane).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from hctrl_sumo.planning.cilqr import CilqrController, shift_controls
from hctrl_sumo.planning.mpc_ipopt import IpoptSolver
from hctrl_sumo.planning.problem import max_violation, objective
from hctrl_sumo.planning.scene import ReferencePath, Scene
from hctrl_sumo.vehicle.bicycle import step

KINDS = ("free", "following", "crossing", "stopped")
LANE = 3.5


@dataclass
class World:
    """A scene's ground truth: the road, the ego state and the obstacles (moving at constant velocity)."""

    path: ReferencePath
    ego: np.ndarray
    obstacles: np.ndarray
    left: np.ndarray | None
    right: np.ndarray | None
    kind: str

    def scene(self) -> Scene:
        return Scene(self.ego.copy(), self.path, self.obstacles.copy(), self.left, self.right)

    def advance(self, action: np.ndarray, controller: CilqrController, dt: float) -> None:
        self.ego = step(self.ego, action, controller.vehicle, dt)
        o = self.obstacles
        o[:, 0] += dt * o[:, 2] * np.cos(o[:, 3])
        o[:, 1] += dt * o[:, 2] * np.sin(o[:, 3])


def _offset(path: ReferencePath, s: np.ndarray, lateral: float) -> np.ndarray:
    pts = path.point_at(s)
    h = np.array([path.heading_at(v) for v in s])
    return pts + lateral * np.column_stack([-np.sin(h), np.cos(h)])


def make_world(kind: str, seed: int, n_obstacles: int = 8, bounds: bool = True) -> World:
    """A seeded scene of ``kind`` (one of :data:`KINDS`) with exactly ``n_obstacles`` obstacles."""
    if kind not in KINDS:
        raise ValueError(f"unknown scene kind {kind!r} (expected one of: {', '.join(KINDS)})")
    rng = np.random.default_rng(seed)
    straight = bool(rng.random() < 0.5)
    radius = np.inf if straight else rng.uniform(150.0, 400.0) * rng.choice([-1.0, 1.0])
    s = np.arange(-30.0, 200.0, 0.5)
    if np.isinf(radius):
        xy = np.column_stack([s, np.zeros_like(s)])
    else:
        th = s / radius
        xy = np.column_stack([radius * np.sin(th), radius * (1 - np.cos(th))])
    path = ReferencePath.from_polyline(xy)
    s0 = 30.0
    p0 = _offset(path, np.array([s0]), rng.uniform(-0.4, 0.4))[0]
    v0 = rng.uniform(1.0, 9.0)
    ego = np.array([p0[0], p0[1], v0, path.heading_at(s0) + rng.uniform(-0.05, 0.05)])
    obs: list[list[float]] = []

    def car(s_at: float, lateral: float, speed: float, heading_offset: float) -> list[float]:
        p = _offset(path, np.array([s_at]), lateral)[0]
        return [p[0], p[1], speed, path.heading_at(s_at) + heading_offset, rng.uniform(4.0, 5.0),
                rng.uniform(1.7, 2.0)]

    if kind == "following":
        obs.append(car(s0 + rng.uniform(15.0, 30.0), 0.0, rng.uniform(1.5, 5.0), 0.0))
    elif kind == "stopped":
        obs.append(car(s0 + rng.uniform(15.0, 35.0), 0.0, 0.0, 0.0))
    elif kind == "crossing":
        s_cross = s0 + rng.uniform(18.0, 35.0)
        for _ in range(2):
            speed = rng.uniform(4.0, 8.0)
            t_cross = rng.uniform(1.0, 3.5)
            side = rng.choice([-1.0, 1.0])
            obs.append(car(s_cross + rng.uniform(-2.0, 2.0), side * speed * t_cross, speed, -side * math.pi / 2))
    while len(obs) < n_obstacles:
        if rng.random() < 0.6:
            # oncoming traffic drives straight (constant velocity): on a curved road it waits, parked
            speed = rng.uniform(3.0, 9.0) if straight else 0.0
            obs.append(car(s0 + rng.uniform(-20.0, 80.0), LANE, speed, math.pi))
        else:
            obs.append(car(s0 + rng.uniform(-20.0, 80.0), rng.choice([-1.0, 1.0]) * rng.uniform(9.0, 14.0), 0.0,
                           0.0))
    left = _offset(path, path.s[::4], LANE + LANE / 2) if bounds else None
    right = _offset(path, path.s[::4], -LANE / 2) if bounds else None
    return World(path, ego, np.array(obs[:n_obstacles], dtype=np.float64), left, right, kind)


@dataclass
class Comparison:
    """Per-replan figures of a comparison run."""

    replan_ms: list[float] = field(default_factory=list)
    ipopt_ms: list[float] = field(default_factory=list)
    cost_ratio: list[float] = field(default_factory=list)
    cilqr_cost: list[float] = field(default_factory=list)
    ipopt_cost: list[float] = field(default_factory=list)
    violations: int = 0
    ipopt_failures: int = 0
    controller_failures: int = 0
    max_violation: float = -math.inf


def compare(world: World, controller: CilqrController, ipopt: IpoptSolver, steps: int, compare_at: tuple[int, ...],
            comparison: Comparison) -> None:
    """Drive ``world`` for ``steps`` replans with ``controller`` (warm-started); at the steps in ``compare_at``
    also solve the same problem with IPOPT from the same initial controls, and record everything."""
    controller.reset()
    for k in range(steps):
        scene = world.scene()
        problem = controller.problem(scene)
        last = controller.last_controls
        warm = None if last is None else shift_controls(last, controller.horizon)
        init = controller.initial_guess(problem, warm)
        t = time.perf_counter()
        out = controller.act(scene, warm_start=init)
        elapsed = (time.perf_counter() - t) * 1e3
        if k > 0:
            comparison.replan_ms.append(elapsed)
        if not out.ok:
            comparison.controller_failures += 1
        viol = max_violation(problem, out.plan, out.controls)
        comparison.max_violation = max(comparison.max_violation, viol)
        if viol > 0:
            comparison.violations += 1
        if k in compare_at:
            t = time.perf_counter()
            states, controls, success, _ = ipopt.solve(problem, init)
            comparison.ipopt_ms.append((time.perf_counter() - t) * 1e3)
            if success and max_violation(problem, states, controls) <= 1e-6:
                j_ipopt = objective(problem, states, controls)
                j_cilqr = objective(problem, out.plan, out.controls)
                comparison.ipopt_cost.append(j_ipopt)
                comparison.cilqr_cost.append(j_cilqr)
                comparison.cost_ratio.append(j_cilqr / j_ipopt)
            else:
                comparison.ipopt_failures += 1
        world.advance(out.action, controller, controller.dt)
