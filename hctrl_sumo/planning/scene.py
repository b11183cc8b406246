"""What a low-level controller sees and returns at one 0.1 s step (the interface every controller has is
:mod:`hctrl_sumo.planning.controller`'s ``Controller``).

All positions are metres in the map's projected frame, headings rad counter-clockwise from the x axis, and
every vehicle (ego and obstacles) is described by its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


class ObservationError(ValueError):
    """An observation with a wrong shape or a non-finite value: a bug in the caller, not a user's mistake."""


def _finite_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    # built at every 0.1 s step: the checks are kept to the few numpy calls they need
    arr = value if type(value) is np.ndarray and value.dtype == np.float64 else np.asarray(value, dtype=np.float64)
    got = arr.shape
    if len(got) != len(shape) or not all(w is None or g == w for g, w in zip(got, shape)):
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ")"
        raise ObservationError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ObservationError(f"{name}: non-finite value {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr


def _cumulative_length(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])


@dataclass(frozen=True)
class ReferencePath:
    """A route's centreline as a polyline with arc length.

    :param xy: (N, 2) points [m], about ``spacing`` apart, N >= 2.
    :param s: (N,) arc length [m] from the first point, strictly increasing.
    """

    xy: np.ndarray
    s: np.ndarray

    def __post_init__(self) -> None:
        xy = _finite_array(self.xy, "path.xy", (None, 2))
        s = _finite_array(self.s, "path.s", (len(xy),))
        if len(xy) < 2:
            raise ObservationError(f"path.xy: expected at least 2 points, got {len(xy)}")
        if np.any(np.diff(s) <= 0):
            raise ObservationError("path.s: arc length must be strictly increasing")
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "s", s)

    @classmethod
    def from_polyline(cls, xy: np.ndarray, spacing: float = 0.5) -> ReferencePath:
        """Resample a polyline (K, 2) [m] to points ``spacing`` metres apart (default 0.5) along its length.

        Repeated points are dropped; the first and last points are kept.
        """
        pts = _finite_array(xy, "path.xy", (None, 2))
        keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
        pts = pts[keep]
        if len(pts) < 2:
            raise ObservationError("path.xy: expected at least 2 distinct points")
        s = _cumulative_length(pts)
        n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
        si = np.linspace(0.0, s[-1], n)
        return cls(np.column_stack([np.interp(si, s, pts[:, 0]), np.interp(si, s, pts[:, 1])]), si)

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.s[-1])

    def project(self, point: np.ndarray) -> tuple[float, float]:
        """Arc length [m] of the nearest point on the path to ``point`` (2,) and the signed lateral offset [m]
        (positive to the left of the direction of travel). Beyond the ends the end segments are extended."""
        p = np.asarray(point, dtype=np.float64)
        a = self.xy[:-1]
        d = np.diff(self.xy, axis=0)
        seg2 = np.einsum("ij,ij->i", d, d)
        t = np.einsum("ij,ij->i", p - a, d) / seg2
        t[1:] = np.maximum(t[1:], 0.0)
        t[:-1] = np.minimum(t[:-1], 1.0)
        q = a + t[:, None] * d
        dist2 = np.einsum("ij,ij->i", p - q, p - q)
        i = int(np.argmin(dist2))
        seg = math.sqrt(seg2[i])
        lateral = (d[i, 0] * (p[1] - a[i, 1]) - d[i, 1] * (p[0] - a[i, 0])) / seg
        return float(self.s[i] + t[i] * seg), float(lateral)

    def point_at(self, s: np.ndarray | float) -> np.ndarray:
        """Point(s) [m] at arc length ``s``, the end segments extended beyond the ends."""
        sa = np.atleast_1d(np.asarray(s, dtype=np.float64))
        i = np.clip(np.searchsorted(self.s, sa, side="right") - 1, 0, len(self.s) - 2)
        t = (sa - self.s[i]) / (self.s[i + 1] - self.s[i])
        out = self.xy[i] + t[:, None] * (self.xy[i + 1] - self.xy[i])
        return out if np.ndim(s) else out[0]

    def heading_at(self, s: float) -> float:
        """Direction [rad] of the segment at arc length ``s``."""
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2))
        d = self.xy[i + 1] - self.xy[i]
        return math.atan2(d[1], d[0])


@dataclass(frozen=True)
class Scene:
    """What a controller sees at one 0.1 s step.

    :param ego: (4,) x [m], y [m], v [m/s], heading [rad] of the ego's centre.
    :param path: the reference path (the task route's centreline).
    :param obstacles: (M, 6) x [m], y [m], v [m/s], heading [rad], length [m], width [m] of the nearest
        vehicles' centres; M may be 0.
    :param left_bound: optional (L, 2) road edge on the left, ordered in the direction of travel.
    :param right_bound: optional (R, 2) road edge on the right, ordered in the direction of travel.
    :param predicted: optional (M, K, 3) future x [m], y [m], heading [rad] of each obstacle at the plan's steps
        0, 1, ... (K >= H+1); read only by a bank whose predictor is the explicitly named ``"oracle"``.
    :param yaw_rates: optional (M,) current yaw rate [rad/s] of each obstacle, counter-clockwise positive; read
        by the ``"constant_turn"`` predictor (which predicts at constant heading without it).
    """

    ego: np.ndarray
    path: ReferencePath
    obstacles: np.ndarray
    left_bound: np.ndarray | None = None
    right_bound: np.ndarray | None = None
    predicted: np.ndarray | None = None
    yaw_rates: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not _well_formed(self):
            self._check()

    def _check(self) -> None:
        """Convert and check every field, raising :class:`ObservationError` on the first bad one."""
        object.__setattr__(self, "ego", _finite_array(self.ego, "ego", (4,)))
        obs = np.asarray(self.obstacles, dtype=np.float64)
        if obs.size == 0:
            obs = np.zeros((0, 6))
        obs = _finite_array(obs, "obstacles", (None, 6))
        if (obs[:, 4:6] <= 0).any():
            raise ObservationError("obstacles: length and width (columns 4, 5) must be positive")
        object.__setattr__(self, "obstacles", obs)
        if not isinstance(self.path, ReferencePath):
            raise ObservationError(f"path: expected a ReferencePath, got {type(self.path).__name__}")
        for name in ("left_bound", "right_bound"):
            value = getattr(self, name)
            if value is not None:
                arr = _finite_array(value, name, (None, 2))
                if len(arr) < 2:
                    raise ObservationError(f"{name}: expected at least 2 points, got {len(arr)}")
                object.__setattr__(self, name, arr)
        if self.predicted is not None:
            pred = _finite_array(self.predicted, "predicted", (len(obs), None, 3))
            object.__setattr__(self, "predicted", pred)
        if self.yaw_rates is not None:
            rates = _finite_array(self.yaw_rates, "yaw_rates", (len(obs),))
            object.__setattr__(self, "yaw_rates", rates)


@numba.njit(cache=True)
def _finite_positive(ego: np.ndarray, obstacles: np.ndarray, left: np.ndarray, right: np.ndarray,
                     rates: np.ndarray) -> bool:
    for arr in (ego.ravel(), obstacles.ravel(), left.ravel(), right.ravel(), rates.ravel()):
        for v in arr:
            if not math.isfinite(v):
                return False
    for j in range(obstacles.shape[0]):
        if obstacles[j, 4] <= 0.0 or obstacles[j, 5] <= 0.0:
            return False
    return True


_NONE = np.zeros((0, 2))
_NO_RATES = np.zeros(0)


def _is_float_array(value: object, ndim: int) -> bool:
    return type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == ndim


def _well_formed(scene: Scene) -> bool:
    """Whether every field already is a float64 array of the right shape with finite values (positive sizes):
    the common case, a scene built by the environment at every 0.1 s step, checked in one compiled pass.
    Anything else goes through :meth:`Scene._check`, which converts and names what is wrong."""
    ego, obs, left, right, rates = scene.ego, scene.obstacles, scene.left_bound, scene.right_bound, scene.yaw_rates
    if scene.predicted is not None or not isinstance(scene.path, ReferencePath):
        return False
    if not (_is_float_array(ego, 1) and ego.shape[0] == 4 and _is_float_array(obs, 2) and obs.shape[1] == 6):
        return False
    for bound in (left, right):
        if bound is not None and not (_is_float_array(bound, 2) and bound.shape[1] == 2 and bound.shape[0] >= 2):
            return False
    if rates is not None and not (_is_float_array(rates, 1) and rates.shape[0] == obs.shape[0]):
        return False
    return _finite_positive(ego, obs, _NONE if left is None else left, _NONE if right is None else right,
                            _NO_RATES if rates is None else rates)


@dataclass(frozen=True)
class ControlOutput:
    """A controller's answer for one step.

    :param action: (2,) acceleration [m/s^2] and front steering [rad] to apply now.
    :param ok: False when the controller failed (the episode should end as a controller failure).
    :param failure: the reason when not ok, e.g. ``"infeasible: obstacle at first step"``.
    :param plan: (H+1, 4) planned states, the first being the observed ego state.
    :param cost: the plan's objective value (without barrier terms); ``inf`` when no plan exists.
    :param controls: (H, 2) planned controls, the first being ``action``.
    :param iterations: solver iterations used.
    """

    action: np.ndarray
    ok: bool
    failure: str | None
    plan: np.ndarray
    cost: float
    controls: np.ndarray | None = None
    iterations: int = 0
