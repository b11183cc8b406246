"""Kinematic bicycle model (Kong, Pfeiffer, Schildbach, Borrelli, IV 2015), discretised exactly.

State ``(x, y, v, heading)``: the vehicle's reference point (its centre, taken as the centre of gravity of the
model, ``lr`` metres ahead of the rear axle and ``lf = wheelbase - lr`` behind the front axle) in metres, speed
in m/s, heading in rad counter-clockwise from the x axis. Control ``(a, delta)``: acceleration in m/s^2 and front
steering angle in rad. Continuous model::

    beta   = atan(lr / wheelbase * tan(delta))        slip angle at the reference point
    x'     = v cos(heading + beta)
    y'     = v sin(heading + beta)
    heading' = v / lr * sin(beta)  =  v * kappa,   kappa = tan(delta) / sqrt(wheelbase^2 + lr^2 tan(delta)^2)
    v'     = a

Exact discretisation. With the controls held for one step ``h`` (zero-order hold), ``beta`` and hence the path
curvature ``kappa`` are constant, so the reference point runs along a circular arc of curvature ``kappa``
whatever the speed profile; only the distance travelled depends on the speed: ``s = v h + a h^2 / 2``, or, when
the car stops inside the step (``v + a h < 0``, the brakes never drive it backwards), ``s = v^2 / (2 |a|)`` and
the new speed is 0. The step is then closed form, with ``phi = kappa s / 2`` and ``sinc(phi) = sin(phi)/phi``::

    x+ = x + s sinc(phi) cos(heading + beta + phi)
    y+ = y + s sinc(phi) sin(heading + beta + phi)
    heading+ = heading + 2 phi
    v+ = max(v + a h, 0)

A straight line (``delta = 0``) at constant speed advances exactly ``v h`` per step; at a constant steering angle
the reference point stays on a circle of radius ``1/kappa = sqrt((wheelbase/tan(delta))^2 + lr^2)`` and the rear
axle on a circle of radius ``wheelbase / tan(delta)`` (with ``lr = 0`` the state is the rear axle and both agree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    """Geometry and actuator limits of the ego car (the bank spec's ``[bank.vehicle]`` table)."""

    length: float = field(metadata={"positive": True, "doc": "body length [m]"})
    width: float = field(metadata={"positive": True, "doc": "body width [m]"})
    wheelbase: float = field(metadata={"positive": True, "doc": "distance between the axles [m]"})
    lr: float = field(metadata={"non_negative": True, "doc": "reference point (centre) to rear axle [m]"})
    accel_max: float = field(metadata={"positive": True, "doc": "largest acceleration [m/s^2]"})
    brake_max: float = field(metadata={"positive": True, "doc": "largest deceleration, as a magnitude [m/s^2]"})
    steer_max: float = field(metadata={"positive": True, "max": 1.5, "doc": "largest front steering angle [rad]"})
    speed_max: float = field(metadata={"positive": True, "doc": "largest speed [m/s]; the smallest is 0"})

    def __post_init__(self) -> None:
        if self.lr > self.wheelbase:
            raise ValueError(f"lr ({self.lr}) must not exceed wheelbase ({self.wheelbase})")

    @property
    def lf(self) -> float:
        """Reference point to front axle [m]."""
        return self.wheelbase - self.lr

    @property
    def circle_offset(self) -> float:
        """The ego is covered by two circles centred this far [m] ahead of and behind its centre."""
        return self.length / 4.0

    @property
    def circle_radius(self) -> float:
        """Radius [m] of the two circles that together cover the ego's body rectangle."""
        return math.hypot(self.length / 4.0, self.width / 2.0)


@numba.njit(cache=True, inline="always")
def sinc(phi: float) -> float:
    """``sin(phi)/phi``, by its series near 0 so that it stays smooth there."""
    if abs(phi) < 1e-4:
        p2 = phi * phi
        return 1.0 - p2 / 6.0 + p2 * p2 / 120.0
    return math.sin(phi) / phi


@numba.njit(cache=True, inline="always")
def sinc_d(phi: float) -> float:
    """Derivative of :func:`sinc`."""
    if abs(phi) < 1e-4:
        return -phi / 3.0 + phi * phi * phi / 30.0
    return (phi * math.cos(phi) - math.sin(phi)) / (phi * phi)


@numba.njit(cache=True)
def advance(x: float, y: float, v: float, psi: float, a: float, delta: float,
            wheelbase: float, lr: float, h: float) -> tuple[float, float, float, float]:
    """One exact step of the model (see the module docstring); controls are used as given (no limits)."""
    t = math.tan(delta)
    den = math.sqrt(wheelbase * wheelbase + lr * lr * t * t)
    kappa = t / den
    beta = math.atan(lr * t / wheelbase)
    v1 = v + a * h
    if v1 < 0.0:
        s = v * v / (-2.0 * a)
        v1 = 0.0
    else:
        s = v * h + 0.5 * a * h * h
    phi = 0.5 * kappa * s
    chord = s * sinc(phi)
    th = psi + beta + phi
    return x + chord * math.cos(th), y + chord * math.sin(th), v1, psi + 2.0 * phi


@numba.njit(cache=True, _nrt=False)
def advance_jac(x: float, y: float, v: float, psi: float, a: float, delta: float,
                wheelbase: float, lr: float, h: float, out: np.ndarray, fx: np.ndarray, fu: np.ndarray) -> None:
    """:func:`advance` with its Jacobians: ``out`` (4,) next state, ``fx`` (4, 4), ``fu`` (4, 2)."""
    t = math.tan(delta)
    sec2 = 1.0 + t * t
    den2 = wheelbase * wheelbase + lr * lr * t * t
    den = math.sqrt(den2)
    kappa = t / den
    dkappa = wheelbase * wheelbase / (den2 * den) * sec2
    beta = math.atan(lr * t / wheelbase)
    dbeta = lr * wheelbase * sec2 / den2
    v1 = v + a * h
    if v1 < 0.0:
        s = v * v / (-2.0 * a)
        ds_dv = -v / a
        ds_da = v * v / (2.0 * a * a)
        v1 = 0.0
        dv1_dv = 0.0
        dv1_da = 0.0
    else:
        s = v * h + 0.5 * a * h * h
        ds_dv = h
        ds_da = 0.5 * h * h
        dv1_dv = 1.0
        dv1_da = h
    phi = 0.5 * kappa * s
    sc = sinc(phi)
    scd = sinc_d(phi)
    chord = s * sc
    th = psi + beta + phi
    c = math.cos(th)
    sn = math.sin(th)
    out[0] = x + chord * c
    out[1] = y + chord * sn
    out[2] = v1
    out[3] = psi + 2.0 * phi
    # chord and direction as functions of the distance s and the curvature kappa
    dch_ds = sc + s * scd * 0.5 * kappa
    dch_dk = s * scd * 0.5 * s
    dth_ds = 0.5 * kappa
    dth_dk = 0.5 * s
    dx_ds = dch_ds * c - chord * sn * dth_ds
    dy_ds = dch_ds * sn + chord * c * dth_ds
    dpsi_ds = kappa
    dx_dd = (dch_dk * c - chord * sn * dth_dk) * dkappa - chord * sn * dbeta
    dy_dd = (dch_dk * sn + chord * c * dth_dk) * dkappa + chord * c * dbeta
    dpsi_dd = s * dkappa
    fx[:, :] = 0.0
    fx[0, 0] = 1.0
    fx[1, 1] = 1.0
    fx[0, 2] = dx_ds * ds_dv
    fx[1, 2] = dy_ds * ds_dv
    fx[2, 2] = dv1_dv
    fx[3, 2] = dpsi_ds * ds_dv
    fx[0, 3] = -chord * sn
    fx[1, 3] = chord * c
    fx[3, 3] = 1.0
    fu[0, 0] = dx_ds * ds_da
    fu[1, 0] = dy_ds * ds_da
    fu[2, 0] = dv1_da
    fu[3, 0] = dpsi_ds * ds_da
    fu[0, 1] = dx_dd
    fu[1, 1] = dy_dd
    fu[2, 1] = 0.0
    fu[3, 1] = dpsi_dd


@numba.njit(cache=True)
def _limited_step(state: np.ndarray, a: float, delta: float, wheelbase: float, lr: float, h: float,
                  accel_max: float, brake_max: float, steer_max: float, speed_max: float) -> np.ndarray:
    a = min(max(a, -brake_max), accel_max)
    # the speed cap acts on the acceleration, so the step stays exact
    a = min(a, (speed_max - state[2]) / h)
    delta = min(max(delta, -steer_max), steer_max)
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = advance(state[0], state[1], state[2], state[3], a, delta, wheelbase, lr, h)
    return out


def step(state: np.ndarray, control: np.ndarray, params: VehicleParams, dt: float = 0.1) -> np.ndarray:
    """Advance the ego one step with its actuator limits applied.

    :param state: (4,) x [m], y [m], v [m/s], heading [rad].
    :param control: (2,) acceleration [m/s^2] and front steering [rad]; clipped to the limits of ``params``,
        and the acceleration also so that the speed stays within [0, speed_max].
    :param params: the vehicle.
    :param dt: step [s], default 0.1.
    :returns: (4,) the next state.
    """
    s = np.asarray(state, dtype=np.float64)
    u = np.asarray(control, dtype=np.float64)
    if s.shape != (4,) or u.shape != (2,):
        raise ValueError(f"state must have shape (4,) and control (2,), got {s.shape} and {u.shape}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(u))):
        raise ValueError("state and control must be finite")
    return _limited_step(s, float(u[0]), float(u[1]), params.wheelbase, params.lr, dt,
                         params.accel_max, params.brake_max, params.steer_max, params.speed_max)


def rollout(state: np.ndarray, controls: np.ndarray, params: VehicleParams, dt: float = 0.1) -> np.ndarray:
    """States (H+1, 4) reached from ``state`` by the controls (H, 2), limits applied as in :func:`step`."""
    u = np.asarray(controls, dtype=np.float64).reshape(-1, 2)
    out = np.empty((len(u) + 1, 4))
    out[0] = state
    for k in range(len(u)):
        out[k + 1] = step(out[k], u[k], params, dt)
    return out


def rear_axle(state: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Position (2,) [m] of the rear axle's midpoint for a state (4,)."""
    return np.array([state[0] - params.lr * math.cos(state[3]), state[1] - params.lr * math.sin(state[3])])


def turning_radius(params: VehicleParams, steer: float) -> tuple[float, float]:
    """Steady-turn radii [m] at steering ``steer`` [rad]: (reference point, rear axle)."""
    rear = params.wheelbase / math.tan(abs(steer))
    return math.hypot(rear, params.lr), rear
