"""The planning problem's data: reference paths, one objective and one set of constraints for every solver."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning import ilqr_kernels as kern
from hctrl_sumo.planning.bank import load_spec_file, make_controller
from hctrl_sumo.planning.benchmark import KINDS, make_world
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.problem import (P_HALF_WIDTH, P_OFFSET, P_ROAD_MARGIN, constraint_values, objective,
                                         simulate)
from hctrl_sumo.planning.scene import ObservationError, ReferencePath, Scene


def test_reference_path_resamples_and_projects() -> None:
    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 7.3]]))
    assert path.length == pytest.approx(17.3)
    assert np.all(np.diff(path.s) <= 0.5 + 1e-9)
    s, lateral = path.project(np.array([4.0, 1.5]))
    assert s == pytest.approx(4.0) and lateral == pytest.approx(1.5)  # left of travel is positive
    s, lateral = path.project(np.array([11.0, 3.0]))
    assert s == pytest.approx(13.0) and lateral == pytest.approx(-1.0)
    np.testing.assert_allclose(path.point_at(20.0), [10.0, 10.0])  # the end segment extends


@pytest.mark.parametrize("seed", range(8))
def test_compiled_cost_and_checks_equal_the_problem_definition(seed: int) -> None:
    spec = load_spec_file(CONTROLLERS_DIR / "cilqr9.toml")
    controller = make_controller(spec, 5.0)
    problem = controller.problem(make_world(KINDS[seed % 4], seed).scene())
    rng = np.random.default_rng(seed)
    controls = np.column_stack([rng.uniform(-5, 3, 40), rng.uniform(-0.5, 0.5, 40) * 0.3])
    controls[:, 0] = np.clip(controls[:, 0], -1.0, 3.0)  # keep the speed positive: the two models then agree
    states = simulate(problem, controls)
    Z = np.empty((41, kern.NX))
    rolled = controls.copy()
    kern.rollout(np.concatenate([problem.x0, problem.u_prev]), rolled, problem.prm, Z)
    np.testing.assert_allclose(Z[:, :4], states, atol=1e-12)
    jt, _ = kern.total_cost(Z, rolled, problem.prm, problem.path, problem.obs_xy, problem.obs_cs, problem.obs_ab,
                            problem.left, problem.right)
    assert jt == pytest.approx(objective(problem, states, controls), rel=1e-10)
    compiled = kern.max_constraints(Z, rolled, problem.prm, problem.obs_xy, problem.obs_cs, problem.obs_ab,
                                    problem.left, problem.right, problem.path)
    numpy_values = constraint_values(problem, states, controls)
    for kind, index in (("accel", kern.KIND_ACCEL), ("steer", kern.KIND_STEER), ("speed", kern.KIND_SPEED),
                        ("obstacle", kern.KIND_OBSTACLE), ("road", kern.KIND_ROAD)):
        assert compiled[index] == pytest.approx(float(numpy_values[kind].max()), abs=1e-9), kind
    # the first-step road check: every state's circles against the whole edges, no margin
    bare = dataclasses.replace(problem, prm=problem.prm.copy())
    bare.prm[P_ROAD_MARGIN] = 0.0
    road = constraint_values(bare, states, controls)["road"]
    for k in range(1, len(states)):
        value = kern.edge_clearance_violation(states[k].copy(), problem.prm[P_OFFSET], problem.prm[P_HALF_WIDTH],
                                              problem.left, problem.right)
        assert value == pytest.approx(float(road[k - 1].max()), abs=1e-9)


def test_oracle_prediction_only_when_asked_for_by_name() -> None:
    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [50.0, 0.0]]))
    car = np.array([[10.0, 0.0, 2.0, 0.0, 4.5, 1.8]])
    future = np.zeros((1, 41, 3))
    future[0, :, 0] = 10.0 - np.arange(41) * 0.1  # reverses: not what constant velocity says
    scene = Scene(np.zeros(4), path, car, predicted=future)
    xy, _ = predict(scene, 40, 0.1)
    np.testing.assert_allclose(xy[0, -1], [18.0, 0.0])
    xy, _ = predict(scene, 40, 0.1, "oracle")
    np.testing.assert_allclose(xy[0, -1], [6.0, 0.0])
    with pytest.raises(ObservationError, match="predicted"):
        predict(Scene(np.zeros(4), path, car), 40, 0.1, "oracle")


def test_constant_turn_follows_the_arc_and_ends_the_turn() -> None:
    from hctrl_sumo.planning.prediction import MAX_TURN, constant_turn

    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [50.0, 0.0]]))
    radius, v = 20.0, 5.0
    # on a circle of radius 20 round the origin, heading north at (20, 0): turning left at v / R
    car = np.array([[radius, 0.0, v, 0.5 * np.pi, 4.5, 1.8]])
    scene = Scene(np.zeros(4), path, car, yaw_rates=np.array([v / radius]))
    xy, heading = predict(scene, 40, 0.1, "constant_turn")
    turned = np.arange(41) * 0.1 * v / radius
    on_arc = turned <= MAX_TURN
    np.testing.assert_allclose(np.hypot(xy[0, on_arc, 0], xy[0, on_arc, 1]), radius, atol=1e-9)
    np.testing.assert_allclose(heading[0], 0.5 * np.pi + np.minimum(turned, MAX_TURN))
    step = np.hypot(*np.diff(xy[0], axis=0).T)
    assert np.all(step <= v * 0.1 + 1e-12) and np.all(step > v * 0.1 * 0.999)  # chords of v*dt arcs
    # no yaw rate (or none given): exactly constant velocity
    straight = Scene(np.zeros(4), path, car, yaw_rates=np.zeros(1))
    np.testing.assert_allclose(predict(straight, 40, 0.1, "constant_turn")[0], predict(straight, 40, 0.1)[0])
    np.testing.assert_allclose(predict(Scene(np.zeros(4), path, car), 40, 0.1, "constant_turn")[0],
                               predict(straight, 40, 0.1)[0])


def test_constant_turn_ignores_heading_noise_of_slow_cars_and_clips_the_rate() -> None:
    from hctrl_sumo.planning.prediction import MAX_YAW_RATE, MIN_TURN_SPEED

    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [50.0, 0.0]]))
    slow = np.array([[0.0, 0.0, 0.5 * MIN_TURN_SPEED, 0.0, 4.5, 1.8], [0.0, 5.0, 8.0, 0.0, 4.5, 1.8]])
    scene = Scene(np.zeros(4), path, slow, yaw_rates=np.array([3.0, -3.0]))
    _, heading = predict(scene, 10, 0.1, "constant_turn")
    np.testing.assert_allclose(heading[0], 0.0)
    np.testing.assert_allclose(heading[1, 1], -MAX_YAW_RATE * 0.1)
    with pytest.raises(ObservationError, match="yaw_rates"):
        Scene(np.zeros(4), path, slow, yaw_rates=np.array([0.1]))
    with pytest.raises(ObservationError, match="yaw_rates"):
        Scene(np.zeros(4), path, slow, yaw_rates=np.array([0.1, np.nan]))


def test_disc_keep_out_zones_cover_the_corners_one_ellipse_leaves_open() -> None:
    """A bus's corner grown by the ego circles' radius lies outside its ellipse but inside its discs."""
    import dataclasses

    from hctrl_sumo.planning.problem import build_problem, obstacle_discs

    spec = load_spec_file(CONTROLLERS_DIR / "cilqr9.toml")
    assert spec.safety.obstacle_shape == "discs"
    bus = np.array([[0.0, 0.0, 0.0, 0.3, 10.0, 2.6], [20.0, 5.0, 4.0, -1.0, 4.5, 1.8]])
    xy, heading = bus[:, None, :2].repeat(2, 1), bus[:, 3:4].repeat(2, 1)
    discs, centres, _ = obstacle_discs(bus, xy, heading)
    assert len(discs) == (4 + 1) + (3 + 1)  # ceil(L / W) + 1 each
    # every point of each box lies in one of its discs
    for j, (x, y, _, h, length, width) in enumerate(bus):
        u, v = np.meshgrid(np.linspace(-length / 2, length / 2, 81), np.linspace(-width / 2, width / 2, 21))
        pts = np.stack([x + u * np.cos(h) - v * np.sin(h), y + u * np.sin(h) + v * np.cos(h)], axis=-1).reshape(-1, 2)
        mine = np.flatnonzero(np.all(discs[:, :2] == bus[j, :2], axis=1))
        gap = np.min([np.hypot(*(pts - centres[i, 0]).T) - discs[i, 4] / 2 for i in mine], axis=0)
        assert gap.max() <= 1e-9
    # an ego circle centre r beyond the bus's front-left corner, diagonally: the ellipse misses it, the discs do not
    r = spec.vehicle.circle_radius
    corner = np.array([5.0, 1.3]) + r / np.sqrt(2) * np.array([1.0, 1.0]) - 1e-3
    c, s = np.cos(0.3), np.sin(0.3)
    centre = np.array([c * corner[0] - s * corner[1], s * corner[0] + c * corner[1]])
    ego = np.array([*(centre - spec.vehicle.circle_offset * np.array([np.cos(0.3), np.sin(0.3)])), 0.0, 0.3])
    path = ReferencePath.from_polyline(np.array([[-50.0, -10.0], [50.0, 20.0]]))
    scene = Scene(ego, path, bus[:1])
    for shape, inside in (("ellipse", False), ("discs", True)):
        safety = dataclasses.replace(spec.safety, obstacle_shape=shape, margin=1e-6, time_gap=0.0)
        problem = build_problem(scene, 5.0, np.zeros(2), spec.vehicle, spec.weights, spec.barrier, safety,
                                spec.solver, spec.dt, 1)
        front = constraint_values(problem, np.vstack([ego, ego]), np.zeros((1, 2)))["obstacle"][0, 0]
        assert (front.max() > 0) == inside, shape
