"""The planning problem's data: reference paths, one objective and one set of constraints for every solver."""

from __future__ import annotations

import numpy as np
import pytest

from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning import ilqr_kernels as kern
from hctrl_sumo.planning.bank import load_spec_file, make_controller
from hctrl_sumo.planning.benchmark import KINDS, make_world
from hctrl_sumo.planning.prediction import predict
from hctrl_sumo.planning.problem import constraint_values, objective, simulate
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
