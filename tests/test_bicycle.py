"""The kinematic bicycle model: its exact discretisation, steady turns, stops and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hctrl_sumo.vehicle.bicycle import VehicleParams, advance, advance_jac, rear_axle, rollout, step, turning_radius

CAR = VehicleParams(length=4.5, width=1.8, wheelbase=2.7, lr=1.35, accel_max=3.0, brake_max=5.0, steer_max=0.5,
                    speed_max=15.0)


def _continuous(state: np.ndarray, a: float, delta: float, p: VehicleParams, h: float, n: int = 2000) -> np.ndarray:
    """Kong et al.'s continuous model integrated with RK4 in n sub-steps (no stop inside the step)."""
    beta = math.atan(p.lr / p.wheelbase * math.tan(delta))

    def f(x: np.ndarray) -> np.ndarray:
        v, psi = x[2], x[3]
        return np.array([v * math.cos(psi + beta), v * math.sin(psi + beta), a,
                         v / p.lr * math.sin(beta) if p.lr > 0 else v * math.tan(delta) / p.wheelbase])

    x = state.astype(float).copy()
    dt = h / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _fit_circle(pts: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.column_stack([2 * pts, np.ones(len(pts))])
    b = (pts**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.array([cx, cy]), math.sqrt(c + cx**2 + cy**2)


def test_straight_line_at_constant_speed_advances_v_dt_per_step() -> None:
    states = rollout(np.array([1.0, -2.0, 7.0, 0.3]), np.zeros((100, 2)), CAR, 0.1)
    travelled = np.hypot(*(states[:, :2] - states[0, :2]).T)
    np.testing.assert_allclose(travelled, 0.7 * np.arange(101), atol=1e-9)
    np.testing.assert_allclose(np.arctan2(*(states[-1, 1::-1] - states[0, 1::-1])), 0.3, atol=1e-12)
    np.testing.assert_allclose(states[:, 2:], np.tile([7.0, 0.3], (101, 1)), atol=0)


@pytest.mark.parametrize("steer", [0.05, 0.2, -0.45])
def test_steady_circle_radius_matches_wheelbase_over_tan_steer(steer: float) -> None:
    states = rollout(np.array([0.0, 0.0, 6.0, 0.0]), np.tile([0.0, steer], (300, 1)), CAR, 0.1)
    _, r_centre = _fit_circle(states[:, :2])
    _, r_rear = _fit_circle(np.array([rear_axle(s, CAR) for s in states]))
    want_centre, want_rear = turning_radius(CAR, steer)
    assert r_rear == pytest.approx(CAR.wheelbase / math.tan(abs(steer)), rel=1e-9)
    assert r_rear == pytest.approx(want_rear, rel=1e-12)
    assert r_centre == pytest.approx(math.hypot(CAR.wheelbase / math.tan(abs(steer)), CAR.lr), rel=1e-9)
    assert r_centre == pytest.approx(want_centre, rel=1e-12)


def test_rear_axle_referenced_form_turns_on_wheelbase_over_tan_steer() -> None:
    rear = VehicleParams(4.5, 1.8, 2.7, 0.0, 3.0, 5.0, 0.5, 15.0)
    states = rollout(np.array([0.0, 0.0, 4.0, 1.0]), np.tile([0.0, 0.3], (200, 1)), rear, 0.1)
    assert _fit_circle(states[:, :2])[1] == pytest.approx(2.7 / math.tan(0.3), rel=1e-9)


@pytest.mark.parametrize("v,a,delta", [(5.0, 1.5, 0.3), (9.0, -4.0, -0.45), (0.5, 2.0, 0.5), (3.0, 0.0, 1e-6)])
def test_one_step_equals_the_continuous_model_under_held_controls(v: float, a: float, delta: float) -> None:
    x0 = np.array([2.0, 1.0, v, -0.7])
    exact = np.array(advance(*x0, a, delta, CAR.wheelbase, CAR.lr, 0.1))
    np.testing.assert_allclose(exact, _continuous(x0, a, delta, CAR, 0.1), atol=1e-10)


def test_braking_stops_the_car_inside_the_step_and_never_reverses() -> None:
    x1 = step(np.array([0.0, 0.0, 0.3, 0.0]), np.array([-5.0, 0.0]), CAR)  # stops after 0.06 s
    assert x1[2] == 0.0
    assert x1[0] == pytest.approx(0.3**2 / (2 * 5.0))
    states = rollout(x1, np.tile([-5.0, 0.2], (10, 1)), CAR)
    np.testing.assert_allclose(states[:, :2], np.tile(x1[:2], (11, 1)))


def test_limits_clip_acceleration_steering_and_speed() -> None:
    x = np.array([0.0, 0.0, 14.9, 0.0])
    fast = step(x, np.array([10.0, 0.0]), CAR)
    assert fast[2] == pytest.approx(15.0)
    hard = step(np.array([0.0, 0.0, 10.0, 0.0]), np.array([-50.0, 0.0]), CAR)
    assert hard[2] == pytest.approx(10.0 - 0.5)
    full = step(np.array([0.0, 0.0, 5.0, 0.0]), np.array([0.0, 2.0]), CAR)
    clipped = step(np.array([0.0, 0.0, 5.0, 0.0]), np.array([0.0, 0.5]), CAR)
    np.testing.assert_array_equal(full, clipped)


def test_jacobians_match_finite_differences() -> None:
    out, fx, fu = np.empty(4), np.empty((4, 4)), np.empty((4, 2))
    for x, u in [((1.0, 2.0, 5.0, 0.3), (0.7, 0.2)), ((0.0, 0.0, 0.3, -1.0), (-4.0, -0.1)),
                 ((0.0, 0.0, 8.0, 2.0), (0.0, 0.0))]:
        xa, ua = np.array(x), np.array(u)
        advance_jac(*xa, *ua, CAR.wheelbase, CAR.lr, 0.1, out, fx, fu)

        def f(xx: np.ndarray, uu: np.ndarray) -> np.ndarray:
            return np.array(advance(*xx, *uu, CAR.wheelbase, CAR.lr, 0.1))

        eps = 1e-6
        num_x = np.column_stack([(f(xa + eps * e, ua) - f(xa - eps * e, ua)) / (2 * eps) for e in np.eye(4)])
        num_u = np.column_stack([(f(xa, ua + eps * e) - f(xa, ua - eps * e)) / (2 * eps) for e in np.eye(2)])
        np.testing.assert_allclose(fx, num_x, atol=1e-7)
        np.testing.assert_allclose(fu, num_u, atol=1e-7)


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        step(np.array([0.0, np.nan, 1.0, 0.0]), np.zeros(2), CAR)
    with pytest.raises(ValueError, match="lr"):
        VehicleParams(4.5, 1.8, 2.7, 3.0, 3.0, 5.0, 0.5, 15.0)
