"""Drivers calibrated on a recording: each vehicle's desired speed, speed factor, acceleration and deceleration."""

from __future__ import annotations

import numpy as np
import pytest
import sumolib

from hctrl_sumo.dataset.tracks import FRAME_S
from hctrl_sumo.dataset.writer import tracks_from_rows
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.drivers import LIMITS, calibrate_drivers, free_flow
from hctrl_sumo.sim.network import network_for


@pytest.fixture(scope="module")
def net() -> sumolib.net.Net:
    return sumolib.net.readNet(str(network_for(MAPS_DIR / "hctrl_intersection.osm").net), withInternal=True)


def _approach(net: sumolib.net.Net) -> tuple[np.ndarray, np.ndarray, float]:
    """A long straight lane of the network: its start point, unit direction and speed."""
    lane = max((ln for e in net.getEdges(withInternal=False) for ln in e.getLanes()), key=lambda ln: ln.getLength())
    shape = np.array(lane.getShape())
    d = shape[-1] - shape[0]
    return shape[0], d / np.linalg.norm(d), lane.getSpeed()


def _platoon(start: np.ndarray, u: np.ndarray, speeds: list[np.ndarray], at: list[float]):
    """Cars on a straight line along ``u``: car k starts ``at[k]`` metres from ``start`` and drives ``speeds[k]``."""
    rows = []
    for k, (v, s0) in enumerate(zip(speeds, at)):
        s = np.concatenate(([0.0], np.cumsum(v[:-1]) * FRAME_S)) + s0
        for f, (sk, vk) in enumerate(zip(s, v)):
            p = start + u * sk
            rows.append((k + 1, f + 1, p[0], p[1], vk * u[0], vk * u[1], np.arctan2(u[1], u[0])))
    a = np.array(rows)
    n = a.shape[0]
    return tracks_from_rows("synthetic.csv", a[:, 0], a[:, 1], np.full(n, "car"), a[:, 2], a[:, 3], a[:, 4],
                            a[:, 5], a[:, 6], np.full(n, 4.5), np.full(n, 1.8))


def test_a_free_driver_gets_its_own_speed_and_accelerations(net: sumolib.net.Net) -> None:
    start, u, lane_speed = _approach(net)
    n = 60
    # Car 1 drives alone, accelerating from 4 to 7 m/s at 1.5 m/s^2, then braking hard, at 5.5 m/s^2, to 0.4 m/s.
    v1 = np.concatenate((4 + 1.5 * FRAME_S * np.arange(20), np.full(20, 7.0), 7 - 5.5 * FRAME_S * np.arange(12),
                         np.full(n - 52, 7 - 5.5 * FRAME_S * 12)))
    # Car 2 drives 3 m/s, 19.5 m behind car 1 and falling back: free. Car 3 follows it 8 m behind: never free.
    v3 = np.full(n, 3.0)
    tracks = _platoon(start, u, [v1, v3, v3], [30.0, 6.0, -6.5])
    free = free_flow(tracks)
    assert free[tracks.track_rows(1)].all() and free[tracks.track_rows(2)].all()
    assert not free[tracks.track_rows(3)].any()
    d = calibrate_drivers(tracks, net)
    assert d[1].estimated and d[1].max_speed == pytest.approx(7.0, abs=0.05)
    assert d[1].speed_factor == pytest.approx(7.0 / lane_speed, rel=0.02)
    assert d[1].accel == pytest.approx(1.5, abs=0.2) and d[1].decel == pytest.approx(5.5, abs=0.3)
    # Car 2 never braked: its deceleration is SUMO's default, the least a calibrated driver plans with.
    assert d[2].decel == LIMITS["decel"][0]
    # Too little free driving: drawn from the recording's estimated drivers, never slower than it drove.
    assert not d[3].estimated and d[3].max_speed >= 3.0
    assert (d[3].max_speed, d[3].speed_factor) in {(d[k].max_speed, d[k].speed_factor) for k in (1, 2)}


def test_calibrated_values_stay_within_their_limits(net: sumolib.net.Net) -> None:
    start, u, _ = _approach(net)
    # A car far too fast and one barely moving: both clipped to the documented limits.
    tracks = _platoon(start, u, [np.full(60, 40.0), np.full(60, 1.2)], [0.0, 20.0])
    for drv in calibrate_drivers(tracks, net).values():
        for name, value in drv.params().items():
            lo, hi = LIMITS[name]
            assert lo <= value <= hi, (name, value)
