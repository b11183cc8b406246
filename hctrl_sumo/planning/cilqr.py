"""Constrained iterative LQR (Chen, Zhan, Tomizuka, ITSC 2017) as a low-level controller.

Each step the controller builds the local problem (:mod:`hctrl_sumo.planning.problem`), starts from its previous
plan shifted by one step (or the bank's warm start), runs the compiled solver
(:func:`hctrl_sumo.planning.ilqr_kernels.solve`: Levenberg-Marquardt regularised backward pass, line-searched
forward pass, convergence test, bounded iterations) and applies the first control. A solve that ends with
non-finite numbers, or a plan whose first step breaks a physical constraint (the ego's body overlapping an
obstacle's, or a road edge), is reported as a controller failure.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hctrl_sumo.planning import ilqr_kernels as kern
from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.problem import (P_HALF_WIDTH, P_OFFSET, P_Q1_ACC, P_Q1_OBS, P_Q1_ROAD, P_Q1_SPEED,
                                         P_Q1_STEER, Problem, build_problem, make_params)
from hctrl_sumo.planning.scene import ControlOutput, ObservationError, Scene
from hctrl_sumo.planning.threads import side_by_side
from hctrl_sumo.vehicle.boxes import overlaps
from hctrl_sumo.vehicle.bicycle import VehicleParams

# a first-step road-edge value above this counts as broken [m]
FIRST_STEP_TOLERANCE = 1e-6
# soft-constraint escalation (see CilqrController.act)
ESCALATIONS = 3
BARRIER_ESCALATION = 10.0
BARRIER_DECAY = 0.8
MAX_SCALE = 1e4
_BARRIER_SCALE = np.array([P_Q1_ACC, P_Q1_STEER, P_Q1_SPEED, P_Q1_OBS, P_Q1_ROAD])  # by ilqr_kernels.KIND_*
# cold-start guess: pure-pursuit look-ahead [s of travel], its minimum [m], speed controller gain [1/s]
PURSUIT_LOOKAHEAD_TIME = 1.0
PURSUIT_LOOKAHEAD_MIN = 4.0
PURSUIT_SPEED_GAIN = 0.5


def shift_controls(controls: np.ndarray, horizon: int) -> np.ndarray:
    """A previous plan's controls shifted one step earlier and brought to ``horizon`` steps (last one repeated)."""
    u = np.asarray(controls, dtype=np.float64).reshape(-1, 2)
    if len(u) == 0:
        return np.zeros((horizon, 2))
    shifted = u[1:] if len(u) > 1 else u
    out = np.empty((horizon, 2))
    m = min(len(shifted), horizon)
    out[:m] = shifted[:m]
    out[m:] = shifted[-1]
    return out


def first_step_failure(problem: Problem, states: np.ndarray) -> str | None:
    """The reason a plan breaks a physical constraint at its first step, or None: the ego's body at step 1
    overlapping an obstacle's predicted body, or an ego circle's side beyond a road edge (without the road
    margin). The barriers keep plans clear of the keep-out zones and margins, which are larger than these."""
    if len(problem.obs_boxes):
        x, y, _, h = states[1]
        ego = np.array([x, y, h, problem.ego_size[0], problem.ego_size[1]])
        if overlaps(ego, problem.obs_boxes).any():
            return "infeasible: obstacle at first step"
    prm = problem.prm
    z = np.ascontiguousarray(states[1], dtype=np.float64)
    if kern.edge_clearance_violation(z, prm[P_OFFSET], prm[P_HALF_WIDTH], problem.left,
                                     problem.right) > FIRST_STEP_TOLERANCE:
        return "infeasible: road edge at first step"
    return None


_FIRST_STEP_FAILURES = {kern.FIRST_STEP_OK: None, kern.FIRST_STEP_OBSTACLE: "infeasible: obstacle at first step",
                        kern.FIRST_STEP_ROAD: "infeasible: road edge at first step"}
""":func:`first_step_failure`'s answers by :func:`hctrl_sumo.planning.ilqr_kernels.first_step_code`."""

_last_problem: list = [None]
"""The last problem built and what it was built from (see :func:`shared_problem`)."""


def shared_problem(controller: "CilqrController", scene: Scene, u_prev: np.ndarray) -> Problem:
    """``controller``'s problem for ``scene``: the last one built, with this controller's parameters, when it was
    built from the same scene and control for the same vehicle, safety, solver, step and horizon (every member
    of a bank planning from one state: only their parameters differ), else a new one."""
    refs = (scene.path, scene.left_bound, scene.right_bound, scene.predicted)
    shared = (controller.vehicle, controller.safety, controller.solver, controller.dt, controller.horizon)
    key = (scene.ego.tobytes(), scene.obstacles.tobytes(),
           None if scene.yaw_rates is None else np.asarray(scene.yaw_rates).tobytes(), u_prev.tobytes())
    last = _last_problem[0]
    if (last is not None and all(a is b for a, b in zip(last[0], refs)) and last[2] == key
            and all(a is b or a == b for a, b in zip(last[1], shared))):
        return dataclasses.replace(last[3], prm=controller.prm)
    problem = build_problem(scene, controller.v_ref, u_prev, controller.vehicle, controller.weights,
                            controller.barrier, controller.safety, controller.solver, controller.dt,
                            controller.horizon, controller.prm)
    _last_problem[0] = (refs, shared, key, problem)
    return problem


def check_warm_start(warm_start: np.ndarray | None, horizon: int) -> np.ndarray | None:
    """Validate a warm start (H', 2) and bring it to ``horizon`` steps (it is used as given, not shifted)."""
    if warm_start is None:
        return None
    u = np.asarray(warm_start, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 2 or len(u) == 0:
        raise ObservationError(f"warm_start: expected shape (H, 2), got {u.shape}")
    if not np.isfinite(u).all():
        raise ObservationError("warm_start: non-finite value")
    if len(u) >= horizon:
        return np.ascontiguousarray(u[:horizon])
    return np.vstack([u, np.repeat(u[-1:], horizon - len(u), axis=0)])


class CilqrController:
    """One CILQR planner with its own reference speed.

    :param v_ref: reference speed [m/s].
    :param vehicle, weights, barrier, safety, solver: the bank's shared parameters.
    :param dt: step [s]. :param horizon: plan length in steps.
    :param name: defaults to ``"cilqr:<v_ref>"``.
    """

    def __init__(self, v_ref: float, vehicle: VehicleParams, weights: CostWeights, barrier: BarrierParams,
                 safety: SafetyParams, solver: SolverParams, dt: float, horizon: int, name: str | None = None):
        self.v_ref = float(v_ref)
        self.vehicle = vehicle
        self.weights = weights
        self.barrier = barrier
        self.safety = safety
        self.solver = solver
        self.dt = float(dt)
        self.horizon = int(horizon)
        self.name = name or f"cilqr:{self.v_ref:g}"
        self._prm = make_params(vehicle, weights, barrier, safety, self.dt, self.v_ref)
        self._controls: np.ndarray | None = None
        self._u_prev = np.zeros(2)
        self._scale = np.ones(len(_BARRIER_SCALE))

    @property
    def prm(self) -> np.ndarray:
        """The flat parameters of this controller's problems (:func:`hctrl_sumo.planning.problem.make_params`)."""
        return self._prm

    @property
    def last_controls(self) -> np.ndarray | None:
        """The controls (H, 2) of the last plan, or None (before the first plan or after a failed solve)."""
        return self._controls

    def reset(self) -> None:
        """Forget the previous plan, control and barrier escalation."""
        self._controls = None
        self._u_prev = np.zeros(2)
        self._scale = np.ones(len(_BARRIER_SCALE))

    def memory(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """What one replan leaves to the next: the last plan's controls, the last control, the barrier scales."""
        return self._controls, self._u_prev.copy(), self._scale.copy()

    def recall(self, memory: tuple[np.ndarray | None, np.ndarray, np.ndarray]) -> None:
        """Go back to a :meth:`memory` (a plan made only to be looked at leaves no trace)."""
        self._controls, u_prev, scale = memory
        self._u_prev, self._scale = u_prev.copy(), scale.copy()

    def problem(self, scene: Scene, u_prev: np.ndarray | None = None) -> Problem:
        """The local problem this controller solves for ``scene``."""
        prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=np.float64)
        return shared_problem(self, scene, prev)

    def initial_guess(self, problem: Problem, warm: np.ndarray | None) -> np.ndarray:
        """The controls to start from: among ``warm`` (H, 2) and three path-following guesses (pure pursuit with
        a speed controller towards v_ref, a gentle stop, and a stop at full braking), the cheapest (barriers
        included) of those that break no constraint, else the cheapest; so a warm start stuck on the wrong side
        of an obstacle can be left. :meth:`act` starts from it."""
        z0 = np.concatenate([problem.x0, problem.u_prev])
        has_warm = warm is not None
        w = np.ascontiguousarray(warm, dtype=np.float64) if has_warm else np.zeros((self.horizon, 2))
        return kern.best_guess(z0, w, has_warm, problem.prm, problem.path, problem.obs_xy, problem.obs_cs,
                               problem.obs_ab, problem.left, problem.right, PURSUIT_LOOKAHEAD_TIME,
                               PURSUIT_LOOKAHEAD_MIN, PURSUIT_SPEED_GAIN)[0]

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        """Replan from ``scene`` and return the first control.

        CILQR runs from :meth:`initial_guess` of the warm start. Exponential barriers are soft: when the converged
        plan still breaks a constraint somewhere along the horizon, the scale ``q1`` of the broken kinds is
        multiplied by ``BARRIER_ESCALATION`` and the solve goes on from that plan, at most ``ESCALATIONS`` times.
        The controller keeps the escalated scales for its next replans and lets them decay back by
        ``BARRIER_DECAY`` per replan that needed none. If the plan still breaks a constraint while the start did
        not, the start is returned instead (a feasible plan is preferred to a cheaper infeasible one). All of it,
        and the first-step check (:func:`first_step_failure`), in one compiled call
        (:func:`hctrl_sumo.planning.ilqr_kernels.plan_one`).

        :param warm_start: (H, 2) controls to start from, used as given; default: this controller's previous
            plan shifted by one step (zeros on the first call).
        :param u_prev: (2,) control applied at the previous step [m/s^2, rad]; default: this controller's last
            action (zeros after :meth:`reset`).
        """
        if not isinstance(scene, Scene):
            raise ObservationError(f"scene: expected a Scene, got {type(scene).__name__}")
        if u_prev is not None:
            u_prev = np.asarray(u_prev, dtype=np.float64)
            if u_prev.shape != (2,) or not np.isfinite(u_prev).all():
                raise ObservationError(f"u_prev: expected 2 finite values, got {u_prev!r}")
        problem = self.problem(scene, u_prev)
        init = check_warm_start(warm_start, self.horizon)
        if init is None and self._controls is not None:
            init = shift_controls(self._controls, self.horizon)
        has_warm = init is not None
        warm = np.ascontiguousarray(init, dtype=np.float64) if has_warm else np.zeros((self.horizon, 2))
        Z, U, jt, total, status, code = kern.plan_one(
            np.concatenate([problem.x0, problem.u_prev]), warm, has_warm, problem.prm, self._scale, _BARRIER_SCALE,
            problem.path, problem.obs_xy, problem.obs_cs, problem.obs_ab, problem.left, problem.right,
            PURSUIT_LOOKAHEAD_TIME, PURSUIT_LOOKAHEAD_MIN, PURSUIT_SPEED_GAIN, *_solver_args(self.solver),
            _obs_boxes(problem), float(problem.ego_size[0]), float(problem.ego_size[1]), FIRST_STEP_TOLERANCE)
        return self._answer(problem.x0, Z[:, :4], U, float(jt), int(total), int(status),
                            _FIRST_STEP_FAILURES[int(code)])

    def _answer(self, x0: np.ndarray, states: np.ndarray, controls: np.ndarray, cost: float, iterations: int,
                status: int, reason: str | None) -> ControlOutput:
        """The output of a solve from ``x0`` and what the controller keeps of it: a diverged solve holds the ego
        and forgets the plan; else the plan is kept, and ``reason`` (None: none) says why its first step breaks
        a physical constraint."""
        finite = np.isfinite(states).all() and np.isfinite(controls).all() and math.isfinite(cost)
        if status == kern.STATUS_NONFINITE or not finite:
            self._controls = None
            hold = np.repeat(x0[None], self.horizon + 1, axis=0)
            return ControlOutput(np.zeros(2), False, "solver diverged", hold, float("inf"),
                                 np.zeros((self.horizon, 2)), iterations)
        self._controls = controls
        self._u_prev = controls[0].copy()
        return ControlOutput(controls[0].copy(), reason is None, reason, states, cost, controls, iterations)


def _solver_args(sp: SolverParams) -> tuple:
    """The solver's settings and the barrier escalation, in the order the compiled solves take them."""
    return (sp.max_iterations, sp.tolerance, sp.mu_init, sp.mu_min, sp.mu_max, sp.mu_factor, sp.line_search_steps,
            ESCALATIONS, BARRIER_ESCALATION, BARRIER_DECAY, MAX_SCALE)


def _obs_boxes(problem: Problem) -> np.ndarray:
    """The obstacles' boxes at the plan's first step, (M, 5), as the compiled first-step check takes them."""
    return np.ascontiguousarray(problem.obs_boxes, dtype=np.float64).reshape(-1, 5)


def group_key(controller: CilqrController) -> tuple:
    """Members with the same key plan from one state in one compiled call (:func:`plan_group`): they share the
    problem's build (vehicle, safety, solver, step, horizon) and the obstacles' barrier steepness."""
    return (controller.vehicle, controller.safety, controller.solver, controller.dt, controller.horizon,
            controller.barrier.obstacle_q2)


def plan_group(controllers: list[CilqrController], scene: Scene, warm_start: np.ndarray | None,
               u_prev: np.ndarray) -> list[ControlOutput]:
    """What each of ``controllers`` (one :func:`group_key`) answers to ``act(scene, warm_start, u_prev)``, from
    one problem build and compiled calls (:func:`hctrl_sumo.planning.ilqr_kernels.solve_members`, the members
    split over :mod:`~hctrl_sumo.planning.threads` side by side); each controller keeps its plan, last control
    and barrier scales as after its own ``act``, and the answers are the same to the last bit. ``warm_start``
    None: every controller starts without one (none may hold a plan)."""
    if any(c.last_controls is not None for c in controllers) and warm_start is None:
        raise ValueError("plan_group: without a warm start no controller may hold a plan")
    u_prev = np.asarray(u_prev, dtype=np.float64)
    lead = controllers[0]
    problem = lead.problem(scene, u_prev)
    init = check_warm_start(warm_start, lead.horizon)
    has_warm = init is not None
    warm = init if has_warm else np.zeros((lead.horizon, 2))
    z0 = np.concatenate([problem.x0, problem.u_prev])
    prms = np.stack([c.prm for c in controllers])
    scales = np.stack([c._scale for c in controllers])
    solver = _solver_args(lead.solver)
    boxes = _obs_boxes(problem)
    n, H = len(controllers), lead.horizon
    shared = kern.member_inputs(z0, prms[0], problem.path, problem.obs_xy, problem.obs_cs, problem.obs_ab,
                                problem.left, problem.right, H, PURSUIT_LOOKAHEAD_TIME, PURSUIT_LOOKAHEAD_MIN,
                                PURSUIT_SPEED_GAIN)
    Zs, Us = np.empty((n, H + 1, kern.NX)), np.empty((n, H, kern.NU))
    costs, iterations = np.empty(n), np.zeros(n, dtype=np.int64)
    statuses, codes = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)

    def solve(which: np.ndarray) -> None:
        kern.solve_members(
            which, z0, warm, has_warm, prms, scales, _BARRIER_SCALE, problem.path, *shared, problem.obs_xy,
            problem.obs_cs, problem.obs_ab, problem.left, problem.right, PURSUIT_LOOKAHEAD_TIME,
            PURSUIT_LOOKAHEAD_MIN, PURSUIT_SPEED_GAIN, *solver, boxes, float(problem.ego_size[0]),
            float(problem.ego_size[1]), FIRST_STEP_TOLERANCE, Zs, Us, costs, iterations, statuses, codes)

    side_by_side(solve, n)
    outputs = []
    for m, c in enumerate(controllers):
        c._scale = scales[m].copy()
        outputs.append(c._answer(problem.x0, Zs[m][:, :4], Us[m], float(costs[m]), int(iterations[m]),
                                 int(statuses[m]), _FIRST_STEP_FAILURES[int(codes[m])]))
    return outputs
