"""The intelligent driver model (Treiber, Hennecke, Helbing 2000) as a bank member: ``kind = "idm"``.

Longitudinally, the IDM's acceleration towards the member's reference speed ``v_ref`` (the desired speed)::

    a = accel * (1 - (v / v_ref)^exponent - (s* / s)^2),   s* = min_gap + v * time_headway + v * dv / (2 sqrt(accel * decel))

for the most constraining leader: the nearest obstacle ahead in the ego's corridor (its predicted centre within
half the two widths plus ``corridor`` of the route's centreline; ``dv`` the ego's speed minus the leader's along
the route), or the near edge of a conflict zone the ego yields at. A conflict zone is where an obstacle's
predicted path enters the corridor ahead; the vehicle predicted to arrive there first has the right of way: the
ego yields unless it clears the zone ``yield_gap`` seconds before the other arrives, or cannot stop before it at
full braking (it is then committed), and goes once the other has left the corridor. The free-road term is bounded
at ``-decel`` (above ``v_ref`` the ego slows down comfortably), and the result by the car's limits.

Laterally, pure pursuit of the route's centreline from the rear axle (look-ahead ``lookahead_time`` seconds of
travel, at least ``lookahead_min`` metres). The plan is this rule rolled out over the bank's horizon against the
obstacles as the bank predicts them; the member has failed, as every member, when the plan's first step breaks a
physical constraint (:mod:`~hctrl_sumo.planning.failure`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hctrl_sumo.planning.controller import BaseController, MemberSetup
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.planning.tracking import car_array, idm_rollout, project, project_tracks


@dataclass(frozen=True)
class IdmParams:
    """An IDM member's parameters (its ``[bank.member.params]`` table); the desired speed is its ``v_ref``."""

    time_headway: float = field(default=1.5, metadata={"positive": True, "doc": "desired time gap to a leader [s]"})
    min_gap: float = field(default=2.0, metadata={"non_negative": True, "doc": "gap kept at standstill [m]"})
    accel: float = field(default=1.5, metadata={"positive": True, "doc": "comfortable acceleration [m/s^2]"})
    decel: float = field(default=2.0, metadata={"positive": True, "doc": "comfortable deceleration [m/s^2]"})
    exponent: float = field(default=4.0, metadata={"positive": True, "doc": "free-road exponent [1]"})
    corridor: float = field(default=0.3, metadata={"non_negative": True,
                                                   "doc": "added to the half-widths of the ego's corridor [m]"})
    yield_gap: float = field(default=1.5, metadata={"non_negative": True,
                                                    "doc": "time the ego must clear a conflict zone before the "
                                                           "other arrives, else it yields [s]"})
    lookahead_time: float = field(default=1.0, metadata={"positive": True, "doc": "pure-pursuit look-ahead [s]"})
    lookahead_min: float = field(default=4.0, metadata={"positive": True, "doc": "smallest look-ahead [m]"})


def _time_to_cover(distance: float, v: float, v_max: float, accel: float) -> float:
    """Seconds to cover ``distance`` [m] from speed ``v``, accelerating at ``accel`` up to ``v_max``."""
    if distance <= 0.0:
        return 0.0
    top = max(v_max, v, 0.1)
    to_top = max(top - v, 0.0) / accel
    run_up = v * to_top + 0.5 * accel * to_top ** 2
    if distance <= run_up:
        return (-v + math.sqrt(v * v + 2.0 * accel * distance)) / accel
    return to_top + (distance - run_up) / top


class IdmController(BaseController):
    """The IDM with conflict-zone yielding and pure-pursuit path tracking (see the module docstring).

    :param params: the IDM parameters (defaults of :class:`IdmParams`).
    """

    def __init__(self, params: IdmParams | None = None) -> None:
        self.params = params or IdmParams()

    def _zones(self, scene: Scene, s_obs: np.ndarray, inside: np.ndarray, s_ego: float) -> list[tuple[float, int]]:
        """The conflict zones the ego yields at: (arc length of the zone's near edge [m], step the other leaves)."""
        p, vehicle, dt = self.params, self.setup.vehicle, self.setup.dt
        v = float(scene.ego[2])
        steps = inside.shape[1]
        zones = []
        for j in np.flatnonzero(~inside[:, 0] & inside.any(axis=1)):
            k_in = int(np.argmax(inside[j]))
            s_c = float(s_obs[j, k_in])
            if s_c <= s_ego:
                continue
            after = np.flatnonzero(~inside[j, k_in:])
            k_out = k_in + int(after[0]) if len(after) else steps
            half = 0.5 * float(max(scene.obstacles[j, 4], scene.obstacles[j, 5]))
            near = s_c - half - 0.5 * vehicle.length
            clear = s_c + half + 0.5 * vehicle.length - s_ego
            if _time_to_cover(clear, v, float(self.setup.v_ref or 0.0), p.accel) + p.yield_gap <= k_in * dt:
                continue  # the ego is there first, by the margin: its right of way
            if v * v / (2.0 * vehicle.brake_max) > near - s_ego:
                continue  # too close to stop before it: committed
            zones.append((s_c - half, k_out))
        return zones

    def initialize(self, setup: MemberSetup) -> None:
        super().initialize(setup)
        p = self.params
        self._idm = np.array([float(setup.v_ref or 0.0), p.time_headway, p.min_gap, p.accel, p.decel, p.exponent,
                              p.lookahead_time, p.lookahead_min])
        self._car = car_array(setup.vehicle)

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        """The IDM's control now and its plan over the horizon (``warm_start`` and ``u_prev`` are not needed)."""
        setup, vehicle = self.setup, self.setup.vehicle
        horizon, path, obstacles = setup.horizon, scene.path, scene.obstacles
        s_ego = project(path.xy, path.s, scene.ego[0], scene.ego[1])[0]
        m = len(obstacles)
        if m:
            xy, heading = predict(scene, horizon, setup.dt, setup.solver.predictor)
            # a window of segments as long as the fastest obstacle's step, twice over
            spacing = float(np.diff(path.s).min())
            window = int(2.0 * float(obstacles[:, 2].max()) * setup.dt / spacing) + 2
            s_obs, d_obs, direction = project_tracks(path.xy, path.s, xy, window)
            on_path = (s_obs > path.s[0]) & (s_obs < path.s[-1])
            inside = on_path & (np.abs(d_obs) < 0.5 * (vehicle.width + obstacles[:, 5:6]) + self.params.corridor)
            v_along = np.maximum(obstacles[:, 2:3] * np.cos(heading - direction), 0.0)
            zones = self._zones(scene, s_obs, inside, s_ego)
        else:
            s_obs = v_along = np.zeros((0, horizon + 1))
            inside = np.zeros((0, horizon + 1), dtype=np.bool_)
            zones = []
        zone_s = np.array([z[0] for z in zones], dtype=np.float64)
        zone_out = np.array([z[1] for z in zones], dtype=np.int64)
        plan, controls = idm_rollout(scene.ego, path.xy, path.s, s_obs, inside, v_along,
                                     np.ascontiguousarray(obstacles[:, 4]), zone_s, zone_out, self._idm, self._car,
                                     setup.dt, horizon)
        failure = self.first_step_failure(scene, plan)
        return ControlOutput(controls[0].copy(), failure is None, failure, plan, 0.0, controls, 0)
