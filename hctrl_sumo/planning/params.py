"""Parameters of the finite-horizon planning problem shared by every planner of a bank (the bank spec's tables).

The problem, solved by CILQR (soft exponential barriers) and by the IPOPT reference (hard constraints) alike::

    minimise  sum_{k=1..H} lateral * d_k^2 + speed * (v_k - v_ref)^2
            + sum_{k=0..H-1} accel * a_k^2 + steer * delta_k^2
                             + accel_rate * ((a_k - a_{k-1}) / dt)^2 + steer_rate * ((delta_k - delta_{k-1}) / dt)^2
    subject to the bicycle model, -brake_max <= a_k <= accel_max, |delta_k| <= steer_max, 0 <= v_k <= speed_max,
               for every predicted obstacle j and both ego circles c:  (dx/A_j)^2 + (dy/B_j)^2 >= 1,
               for every road edge:  signed distance of each ego circle's centre to it >= width/2 + road_margin,

where ``d_k`` is the distance from the ego centre to the reference polyline, ``(dx, dy)`` an ego circle's centre in
the obstacle's frame, ``A_j = length_j/2 + r + margin + time_gap * v_j`` and ``B_j = width_j/2 + r + margin`` with
``r`` the ego circles' radius, and ``a_{-1}, delta_{-1}`` the control applied at the previous step.

With ``obstacle_shape = "discs"`` (the bundled bank's choice) each obstacle j is first replaced by ``n_j =
ceil(length_j / width_j) + 1`` discs along its axis, each of radius ``rho_j = hypot(length_j / (2 n_j), width_j / 2)``
(the half-diagonal of its slice, so their union contains the whole box), and the ellipses above are taken round
the discs: ``A = rho_j + r + margin + time_gap * v_j``, ``B = rho_j + r + margin``. One ellipse round the box
(``"ellipse"``) does not contain the box's corners grown by ``r``: an ego circle can touch a corner, most of all a
long vehicle's, while every ellipse constraint holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class CostWeights:
    """Objective weights (``[bank.weights]``)."""

    lateral: float = field(metadata={"positive": True, "doc": "squared distance to the reference path [1/m^2]"})
    speed: float = field(metadata={"positive": True, "doc": "squared speed error to v_ref [1/(m/s)^2]"})
    accel: float = field(metadata={"positive": True, "doc": "squared acceleration [1/(m/s^2)^2]"})
    steer: float = field(metadata={"positive": True, "doc": "squared front steering angle [1/rad^2]"})
    accel_rate: float = field(metadata={"positive": True, "doc": "squared jerk [1/(m/s^3)^2]"})
    steer_rate: float = field(metadata={"positive": True, "doc": "squared steering rate [1/(rad/s)^2]"})


@dataclass(frozen=True)
class BarrierParams:
    """CILQR's exponential barriers ``q1 * exp(q2 * g)`` for constraints ``g <= 0`` (``[bank.barrier]``).

    ``g`` is dimensionless for obstacles (``1 - (dx/A)^2 - (dy/B)^2``), metres for road edges, m/s^2 for the
    acceleration, rad for the steering and m/s for the speed limit.
    """

    obstacle_q1: float = field(metadata={"positive": True, "doc": "obstacle barrier scale [cost]"})
    obstacle_q2: float = field(metadata={"positive": True, "doc": "obstacle barrier steepness [1]"})
    road_q1: float = field(metadata={"positive": True, "doc": "road-edge barrier scale [cost]"})
    road_q2: float = field(metadata={"positive": True, "doc": "road-edge barrier steepness [1/m]"})
    accel_q1: float = field(metadata={"positive": True, "doc": "acceleration-limit barrier scale [cost]"})
    accel_q2: float = field(metadata={"positive": True, "doc": "acceleration-limit barrier steepness [1/(m/s^2)]"})
    steer_q1: float = field(metadata={"positive": True, "doc": "steering-limit barrier scale [cost]"})
    steer_q2: float = field(metadata={"positive": True, "doc": "steering-limit barrier steepness [1/rad]"})
    speed_q1: float = field(metadata={"positive": True, "doc": "speed-limit barrier scale [cost]"})
    speed_q2: float = field(metadata={"positive": True, "doc": "speed-limit barrier steepness [1/(m/s)]"})


@dataclass(frozen=True)
class SafetyParams:
    """Keep-out margins (``[bank.safety]``)."""

    margin: float = field(metadata={"positive": True, "doc": "clearance added to both ellipse semi-axes [m]"})
    time_gap: float = field(metadata={"non_negative": True,
                                      "doc": "longitudinal semi-axis grows by time_gap * obstacle speed [s]"})
    road_margin: float = field(metadata={"non_negative": True,
                                         "doc": "clearance between the ego's side and a road edge [m]"})
    obstacle_shape: str = field(default="ellipse", metadata={
        "choices": ("ellipse", "discs"),
        "doc": "keep-out zone of each obstacle: one ellipse round its box, or a row of discs that covers "
               "the box's corners too (ceil(length / width) + 1 discs along its axis)"})


@dataclass(frozen=True)
class SolverParams:
    """Solver settings and the size of the local problem (``[bank.solver]``)."""

    max_iterations: int = field(metadata={"positive": True, "doc": "iLQR iterations per replan [1]"})
    tolerance: float = field(metadata={"positive": True, "doc": "stop when the relative cost decrease is below [1]"})
    mu_init: float = field(metadata={"positive": True, "doc": "initial Levenberg-Marquardt regularisation [1]"})
    mu_min: float = field(metadata={"positive": True, "doc": "smallest regularisation [1]"})
    mu_max: float = field(metadata={"positive": True, "doc": "give up improving above this regularisation [1]"})
    mu_factor: float = field(metadata={"positive": True, "min": 1.5, "doc": "regularisation growth factor [1]"})
    line_search_steps: int = field(metadata={"positive": True, "doc": "step halvings tried in the line search [1]"})
    path_behind: float = field(metadata={"positive": True, "doc": "reference path kept behind the ego [m]"})
    path_ahead: float = field(metadata={"positive": True, "doc": "reference path kept ahead of the ego [m]"})
    path_spacing: float = field(metadata={"positive": True, "doc": "resampled spacing of that path window [m]"})
    bound_points: int = field(metadata={"positive": True, "min": 2, "doc": "points per resampled road edge [1]"})
    predictor: str = field(default="constant_velocity",
                           metadata={"choices": ("constant_velocity", "constant_turn", "oracle"),
                                     "doc": "obstacle prediction: 'constant_velocity', 'constant_turn' (keeps "
                                            "Scene.yaw_rates), 'oracle' (Scene.predicted; analysis only)"})
    ipopt_max_iterations: int = field(default=500, metadata={"positive": True,
                                                             "doc": "IPOPT iteration limit (ipopt planner) [1]"})
