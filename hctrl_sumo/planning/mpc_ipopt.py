"""The reference planner: the same finite-horizon problem as CILQR, with hard constraints, solved by IPOPT.

Built with casadi's ``Opti`` from the same :class:`~hctrl_sumo.planning.problem.Problem` data (path window, predicted
obstacles and their ellipses, road-edge windows, limits, weights), the same exact bicycle step and the same
objective; only the constraints differ in kind: hard here, exponential barriers in CILQR. The speed bound
``v >= 0`` is a constraint here, where CILQR's model stops the car instead; on plans that respect it the two
models agree exactly. One ``Opti`` is built per problem shape and reused with new parameter values.
It is also a bank member (``planner = "ipopt"``), an MPC that is accurate but slow.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hctrl_sumo.planning.cilqr import check_warm_start, first_step_failure, shift_controls
from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.problem import (P_ACCEL_MAX, P_BRAKE_MAX, P_DT, P_HALF_WIDTH, P_LR, P_OFFSET,
                                         P_ROAD_MARGIN, P_SPEED_MAX, P_STEER_MAX, P_VREF, P_W_ACCEL, P_W_ACCEL_RATE,
                                         P_W_LAT, P_W_SPEED, P_W_STEER, P_W_STEER_RATE, P_WHEELBASE, Problem,
                                         build_problem, objective, simulate)
from hctrl_sumo.planning.scene import ControlOutput, ObservationError, Scene
from hctrl_sumo.vehicle.bicycle import VehicleParams


def _sinc(phi: ca.SX) -> ca.SX:
    small = ca.fabs(phi) < 1e-4
    safe = ca.if_else(small, 1.0, phi)
    return ca.if_else(small, 1 - phi**2 / 6 + phi**4 / 120, ca.sin(safe) / safe)


def _step(x: ca.SX, u: ca.SX, wheelbase: float, lr: float, h: float) -> ca.SX:
    t = ca.tan(u[1])
    kappa = t / ca.sqrt(wheelbase**2 + lr**2 * t**2)
    beta = ca.atan(lr * t / wheelbase)
    s = x[2] * h + 0.5 * u[0] * h**2
    phi = 0.5 * kappa * s
    chord = s * _sinc(phi)
    th = x[3] + beta + phi
    return ca.vertcat(x[0] + chord * ca.cos(th), x[1] + chord * ca.sin(th), x[2] + u[0] * h, x[3] + 2 * phi)


def _nearest_function(n: int) -> ca.Function:
    """Squared distance from a point to a polyline of ``n`` points (ends extended) and the nearest segment's cross
    product (same conventions as the compiled solver), as one casadi function: built once per ``n`` and inlined
    at every call, so that the unrolled graph is made in C++ rather than op by op in Python."""
    px, py = ca.SX.sym("px"), ca.SX.sym("py")
    poly = ca.SX.sym("poly", n, 2)
    best = None
    best_cross = None
    for i in range(n - 1):
        ax, ay = poly[i, 0], poly[i, 1]
        dx, dy = poly[i + 1, 0] - ax, poly[i + 1, 1] - ay
        t = ((px - ax) * dx + (py - ay) * dy) / (dx**2 + dy**2)
        if i > 0:
            t = ca.fmax(t, 0)
        if i < n - 2:
            t = ca.fmin(t, 1)
        d2 = (px - ax - t * dx) ** 2 + (py - ay - t * dy) ** 2
        cross = dx * (py - ay) - dy * (px - ax)
        if best is None:
            best, best_cross = d2, cross
        else:
            closer = d2 < best
            best_cross = ca.if_else(closer, cross, best_cross)
            best = ca.fmin(best, d2)
    return ca.Function("nearest", [px, py, poly], [best, best_cross])


class _OptiProblem:
    """An ``Opti`` for one problem shape: horizon H, M obstacles, P path points, Kl/Kr road-edge points."""

    def __init__(self, prm: np.ndarray, H: int, M: int, P: int, Kl: int, Kr: int, max_iter: int):
        wheelbase, lr, h = float(prm[P_WHEELBASE]), float(prm[P_LR]), float(prm[P_DT])
        self.shape = (H, M, P, Kl, Kr)
        Xs = ca.SX.sym("X", 4, H + 1)
        Us = ca.SX.sym("U", 2, H)
        up = ca.SX.sym("u_prev", 2)
        vref = ca.SX.sym("v_ref")
        path = ca.SX.sym("path", P, 2)
        w = ca.SX.sym("w", 6)
        cost = 0
        near_path = _nearest_function(P)
        for k in range(1, H + 1):
            d2, _ = near_path(Xs[0, k], Xs[1, k], path)
            cost += w[0] * d2 + w[1] * (Xs[2, k] - vref) ** 2
        prev = up
        for k in range(H):
            du = (Us[:, k] - prev) / h
            cost += w[2] * Us[0, k] ** 2 + w[3] * Us[1, k] ** 2 + w[4] * du[0] ** 2 + w[5] * du[1] ** 2
            prev = Us[:, k]
        f_cost = ca.Function("cost", [Xs, Us, up, vref, path, w], [cost])
        x1 = ca.SX.sym("x", 4)
        u1 = ca.SX.sym("u", 2)
        f_step = ca.Function("step", [x1, u1], [_step(x1, u1, wheelbase, lr, h)]).map(H)

        off = ca.SX.sym("off")
        cos_s, sin_s = ca.cos(Xs[3, 1:]), ca.sin(Xs[3, 1:])
        circles = [(Xs[0, 1:] + sg * off * cos_s, Xs[1, 1:] + sg * off * sin_s) for sg in (1.0, -1.0)]
        ox = ca.SX.sym("ox", M, H + 1)
        oy = ca.SX.sym("oy", M, H + 1)
        oc = ca.SX.sym("oc", M, H + 1)
        osn = ca.SX.sym("os", M, H + 1)
        ab = ca.SX.sym("ab", M, 2)
        g_obs = []
        for cx, cy in circles:
            for j in range(M):
                rx = cx - ox[j, 1:]
                ry = cy - oy[j, 1:]
                lon = rx * oc[j, 1:] + ry * osn[j, 1:]
                lat = -rx * osn[j, 1:] + ry * oc[j, 1:]
                g_obs.append(1 - lon**2 / ab[j, 0] ** 2 - lat**2 / ab[j, 1] ** 2)
        f_obs = ca.Function("obs", [Xs, off, ox, oy, oc, osn, ab], [ca.horzcat(*g_obs).T if g_obs else ca.SX(0, 1)])
        need = float(prm[P_HALF_WIDTH] + prm[P_ROAD_MARGIN])
        left = ca.SX.sym("left", Kl, 2)
        right = ca.SX.sym("right", Kr, 2)
        g_road = []
        for poly, n, side in ((left, Kl, -1.0), (right, Kr, 1.0)):
            if n < 2:
                continue
            near_edge = _nearest_function(n)
            for cx, cy in circles:
                for k in range(H):
                    d2, cross = near_edge(cx[k], cy[k], poly)
                    sd = ca.sqrt(d2 + 1e-12) * ca.if_else(side * cross >= 0, 1.0, -1.0)
                    g_road.append(need - sd)
        f_road = ca.Function("road", [Xs, off, left, right], [ca.vertcat(*g_road) if g_road else ca.SX(0, 1)])

        opti = ca.Opti()
        self.X = opti.variable(4, H + 1)
        self.U = opti.variable(2, H)
        self.p_x0 = opti.parameter(4)
        self.p_up = opti.parameter(2)
        self.p_vref = opti.parameter()
        self.p_path = opti.parameter(P, 2)
        self.p_w = opti.parameter(6)
        self.p_ox = opti.parameter(M, H + 1)
        self.p_oy = opti.parameter(M, H + 1)
        self.p_oc = opti.parameter(M, H + 1)
        self.p_os = opti.parameter(M, H + 1)
        self.p_ab = opti.parameter(M, 2)
        self.p_left = opti.parameter(Kl, 2)
        self.p_right = opti.parameter(Kr, 2)
        self.p_off = opti.parameter()
        X, U = self.X, self.U
        opti.minimize(f_cost(X, U, self.p_up, self.p_vref, self.p_path, self.p_w))
        opti.subject_to(X[:, 0] == self.p_x0)
        opti.subject_to(X[:, 1:] == f_step(X[:, :-1], U))
        opti.subject_to(opti.bounded(-float(prm[P_BRAKE_MAX]), U[0, :], float(prm[P_ACCEL_MAX])))
        opti.subject_to(opti.bounded(-float(prm[P_STEER_MAX]), U[1, :], float(prm[P_STEER_MAX])))
        opti.subject_to(opti.bounded(0.0, X[2, 1:], float(prm[P_SPEED_MAX])))
        if M:
            opti.subject_to(f_obs(X, self.p_off, self.p_ox, self.p_oy, self.p_oc, self.p_os, self.p_ab) <= 0)
        if Kl >= 2 or Kr >= 2:
            opti.subject_to(f_road(X, self.p_off, self.p_left, self.p_right) <= 0)
        opti.solver("ipopt", {"expand": True, "print_time": False},
                    {"print_level": 0, "sb": "yes", "max_iter": int(max_iter)})
        self.opti = opti

    def solve(self, problem: Problem, init_controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, str]:
        opti = self.opti
        prm = problem.prm
        opti.set_value(self.p_x0, problem.x0)
        opti.set_value(self.p_up, problem.u_prev)
        opti.set_value(self.p_vref, float(prm[P_VREF]))
        opti.set_value(self.p_path, problem.path)
        opti.set_value(self.p_w, prm[[P_W_LAT, P_W_SPEED, P_W_ACCEL, P_W_STEER, P_W_ACCEL_RATE, P_W_STEER_RATE]])
        opti.set_value(self.p_off, float(prm[P_OFFSET]))
        if self.shape[1]:
            opti.set_value(self.p_ox, problem.obs_xy[..., 0])
            opti.set_value(self.p_oy, problem.obs_xy[..., 1])
            opti.set_value(self.p_oc, problem.obs_cs[..., 0])
            opti.set_value(self.p_os, problem.obs_cs[..., 1])
            opti.set_value(self.p_ab, problem.obs_ab)
        if self.shape[3]:
            opti.set_value(self.p_left, problem.left)
        if self.shape[4]:
            opti.set_value(self.p_right, problem.right)
        init_states = simulate(problem, init_controls)
        opti.set_initial(self.X, init_states.T)
        opti.set_initial(self.U, init_controls.T)
        try:
            sol = opti.solve()
            X, U = sol.value(self.X), sol.value(self.U)
        except RuntimeError:
            X, U = opti.debug.value(self.X), opti.debug.value(self.U)
        stats = opti.stats()
        return (np.asarray(X, dtype=np.float64).T.reshape(-1, 4), np.asarray(U, dtype=np.float64).T.reshape(-1, 2),
                bool(stats.get("success", False)), str(stats.get("return_status", "")))


class IpoptSolver:
    """Solves :class:`Problem` instances with IPOPT, keeping one ``Opti`` per problem shape."""

    def __init__(self, max_iterations: int = 500):
        self.max_iterations = int(max_iterations)
        self._cache: dict[tuple[int, ...], _OptiProblem] = {}

    def solve(self, problem: Problem, init_controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, str]:
        """Solve from ``init_controls`` (H, 2); returns states (H+1, 4), controls (H, 2), success, IPOPT status."""
        shape = (problem.horizon, len(problem.obs_ab), len(problem.path), len(problem.left), len(problem.right))
        key = shape + tuple(np.round(problem.prm[[P_WHEELBASE, P_LR, P_DT, P_BRAKE_MAX, P_ACCEL_MAX, P_STEER_MAX,
                                                  P_SPEED_MAX, P_HALF_WIDTH, P_ROAD_MARGIN]], 12))
        opti = self._cache.get(key)
        if opti is None:
            opti = self._cache[key] = _OptiProblem(problem.prm, *shape, self.max_iterations)
        return opti.solve(problem, np.asarray(init_controls, dtype=np.float64))


class IpoptController:
    """A bank member that plans with IPOPT on the same problem as CILQR (slow; a reference and a baseline)."""

    def __init__(self, v_ref: float, vehicle: VehicleParams, weights: CostWeights, barrier: BarrierParams,
                 safety: SafetyParams, solver: SolverParams, dt: float, horizon: int, name: str | None = None):
        self.v_ref = float(v_ref)
        self.vehicle = vehicle
        self.weights = weights
        self.barrier = barrier
        self.safety = safety
        self.solver_params = solver
        self.dt = float(dt)
        self.horizon = int(horizon)
        self.name = name or f"ipopt:{self.v_ref:g}"
        self._ipopt = IpoptSolver(solver.ipopt_max_iterations)
        self._controls: np.ndarray | None = None
        self._u_prev = np.zeros(2)

    def reset(self) -> None:
        self._controls = None
        self._u_prev = np.zeros(2)

    def memory(self) -> tuple[np.ndarray | None, np.ndarray]:
        """What one replan leaves to the next: the last plan's controls and the last control."""
        return self._controls, self._u_prev.copy()

    def recall(self, memory: tuple[np.ndarray | None, np.ndarray]) -> None:
        """Go back to a :meth:`memory`."""
        self._controls, u_prev = memory
        self._u_prev = u_prev.copy()

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        """As :meth:`CilqrController.act`, solved by IPOPT; a solve IPOPT does not finish is a failure."""
        if not isinstance(scene, Scene):
            raise ObservationError(f"scene: expected a Scene, got {type(scene).__name__}")
        prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=np.float64)
        problem = build_problem(scene, self.v_ref, prev, self.vehicle, self.weights, self.barrier, self.safety,
                                self.solver_params, self.dt, self.horizon)
        init = check_warm_start(warm_start, self.horizon)
        if init is None:
            init = (np.zeros((self.horizon, 2)) if self._controls is None
                    else shift_controls(self._controls, self.horizon))
        states, controls, success, status = self._ipopt.solve(problem, init)
        if not (success and np.all(np.isfinite(states)) and np.all(np.isfinite(controls))):
            self._controls = None
            hold = np.repeat(problem.x0[None], self.horizon + 1, axis=0)
            return ControlOutput(np.zeros(2), False, f"solver failed: {status}", hold, float("inf"),
                                 np.zeros((self.horizon, 2)))
        failure = first_step_failure(problem, states)
        self._controls = controls
        self._u_prev = controls[0].copy()
        return ControlOutput(controls[0].copy(), failure is None, failure, states,
                             objective(problem, states, controls), controls)
