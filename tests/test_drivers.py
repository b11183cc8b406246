"""Drivers calibrated on a recording: each vehicle's desired speed, speed factor, acceleration and deceleration."""

from __future__ import annotations

import numpy as np
import pytest
import sumolib

from hctrl_sumo.dataset.tracks import FRAME_S
from hctrl_sumo.dataset.writer import tracks_from_rows
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.drivers import KRAUSS_ACCEL_SHARE, LANE_MATCH_M, LIMITS, calibrate_drivers, free_flow, lane_speeds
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
    # Its recorded acceleration is what a dawdling Krauss driver reaches of a higher parameter.
    assert d[1].accel == pytest.approx(1.5 / KRAUSS_ACCEL_SHARE, abs=0.2) and d[1].decel == pytest.approx(5.5, abs=0.3)
    # Car 2 never braked: its deceleration is SUMO's default, the least a calibrated driver plans with.
    assert d[2].decel == LIMITS["decel"][0]
    # Too little free driving: drawn from the recording's estimated drivers, never slower than it drove.
    assert not d[3].estimated and d[3].max_speed >= 3.0
    assert (d[3].max_speed, d[3].speed_factor) in {(d[k].max_speed, d[k].speed_factor) for k in (1, 2)}


def test_a_track_too_short_to_estimate_is_never_slower_than_it_drove(net: sumolib.net.Net) -> None:
    start, u, lane_speed = _approach(net)
    # Car 1 cruises at 4 m/s for 6 s; car 2, 40 m ahead, is seen for 1.5 s only, at 8 m/s.
    tracks = _platoon(start, u, [np.full(60, 4.0), np.full(15, 8.0)], [0.0, 40.0])
    d = calibrate_drivers(tracks, net)
    assert d[1].estimated and not d[2].estimated
    # Drawn from car 1, its wish raised to its own top speed on the straight and over the lane's speed.
    assert d[2].max_speed >= 8.0
    assert d[2].speed_factor == pytest.approx(8.0 / lane_speed, rel=0.02)
    assert d[2].speed_factor > d[1].speed_factor


@pytest.mark.parametrize("accel", [1.5, 2.4])
def test_a_sumo_driver_recorded_gets_its_own_acceleration_back(net: sumolib.net.Net, accel: float) -> None:
    """A SUMO driver (Krauss, SUMO's default imperfection) recorded speeding up from a standstill is calibrated
    with the acceleration it was given, so that SUMO drives the calibrated one as fast as it was recorded."""
    from hctrl_sumo.sim.session import SumoSession

    net_file = network_for(MAPS_DIR / "hctrl_intersection.osm").net
    lane = max((ln for e in sumolib.net.readNet(str(net_file)).getEdges() for ln in e.getLanes()),
               key=lambda ln: ln.getLength())
    shape = np.array(lane.getShape())
    u = (shape[-1] - shape[0]) / np.linalg.norm(shape[-1] - shape[0])
    got = []
    for seed in range(3):
        with SumoSession(net_file, seed=seed) as sim:
            sim.add_route("r", [lane.getEdge().getID()])
            sim.add_vehicle("a", "r", depart_pos="0", depart_speed="0", driver={"accel": accel, "speedFactor": 1.0})
            speeds = []
            for _ in range(120):  # until it leaves the 70 m lane
                sim.step()
                if "a" in sim.vehicle_ids():
                    speeds.append(sim.api.vehicle.getSpeed("a"))
        drivers = calibrate_drivers(_platoon(shape[0], u, [np.array(speeds)], [0.0]), net)
        got.append(drivers[1].accel)
    assert np.median(got) == pytest.approx(accel, rel=0.06), got


def test_calibrated_values_stay_within_their_limits(net: sumolib.net.Net) -> None:
    start, u, _ = _approach(net)
    # A car far too fast and one barely moving: both clipped to the documented limits.
    tracks = _platoon(start, u, [np.full(60, 40.0), np.full(60, 1.2)], [0.0, 20.0])
    for drv in calibrate_drivers(tracks, net).values():
        for name, value in drv.params().items():
            lo, hi = LIMITS[name]
            assert lo <= value <= hi, (name, value)


def test_a_replayed_follower_handed_to_sumo_drives_with_its_calibrated_driver() -> None:
    """A recorded vehicle closing in on the ego from behind is handed to SUMO with the driver calibrated on its own
    track, as reactive mode drives it, not with SUMO's default car."""
    import gymnasium as gym

    from hctrl_sumo.sim.reactive import drivers_for

    env = gym.make("hctrl/Roundabout-v0", config={"agents": "replay", "reactive_followers": True})
    try:
        env.reset(seed=0)
        u = env.unwrapped
        traffic, episode = u.traffic, u.episode
        world = traffic.world
        api = world.session.api
        drivers = drivers_for(world.lane_index(), traffic.tracks)
        released = {}
        for j, vid in enumerate(episode.others_ids):
            x, y, v, h = episode.others[j, :4]
            # The ego 8 m ahead of it, standing: it is a faster follower in the ego's lane.
            ego = np.array([x + 8.0 * np.cos(h), y + 8.0 * np.sin(h), 0.0, h])
            traffic.hand_off_followers(ego, (4.5, 1.8), [vid], episode.others[j:j + 1])
            released = dict(traffic.recorded.released)
            if released:
                break
        assert released, "no recorded vehicle could be handed to SUMO"
        (tid, sumo_id), = released.items()
        drv = drivers[tid]
        got = (api.vehicle.getMaxSpeed(sumo_id), api.vehicle.getSpeedFactor(sumo_id), api.vehicle.getAccel(sumo_id),
               api.vehicle.getDecel(sumo_id))
        assert got == pytest.approx((drv.max_speed, drv.speed_factor, drv.accel, drv.decel))
        env.step(0)  # and SUMO drives it on
        assert sumo_id in api.vehicle.getIDList() or sumo_id in api.simulation.getArrivedIDList()
    finally:
        env.close()


def test_lane_speeds_are_those_of_the_nearest_lane_going_the_same_way(net: sumolib.net.Net) -> None:
    """Every point against every lane segment of the network, the direct way: the nearest segment within 45 degrees
    of the point's heading gives its lane's speed, NaN where none is within the match distance."""
    shapes = [(np.array(ln.getShape())[:, :2], ln.getSpeed()) for e in net.getEdges(withInternal=True)
              for ln in e.getLanes() if ln.allows("passenger")]
    a = np.concatenate([s[:-1] for s, _ in shapes])
    d = np.concatenate([np.diff(s, axis=0) for s, _ in shapes])
    speed = np.concatenate([np.full(len(s) - 1, v) for s, v in shapes])
    rng = np.random.default_rng(4)
    # points near the lanes (on them, beside them, just past the match distance) and anywhere in the network's box
    pick = rng.integers(len(a), size=3000)
    along = a[pick] + rng.uniform(0.0, 1.0, (3000, 1)) * d[pick]
    near = along + rng.normal(0.0, LANE_MATCH_M, (3000, 2))
    box = rng.uniform(a.min(axis=0) - 20.0, a.max(axis=0) + 20.0, (1000, 2))
    p = np.concatenate([near, box])
    psi = np.concatenate([np.arctan2(d[pick, 1], d[pick, 0]) + rng.normal(0.0, 0.6, 3000),
                          rng.uniform(-np.pi, np.pi, 1000)])
    got = lane_speeds(net, p[:, 0], p[:, 1], psi)
    rel = p[:, None, :] - a[None]
    t = np.clip(np.einsum("kij,ij->ki", rel, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    dist = np.hypot(*np.moveaxis(rel - t[..., None] * d[None], -1, 0))
    turn = np.abs((psi[:, None] - np.arctan2(d[:, 1], d[:, 0])[None] + np.pi) % (2 * np.pi) - np.pi)
    dist[turn > np.pi / 4] = np.inf
    best = np.argmin(dist, axis=1)
    want = np.where(dist[np.arange(len(p)), best] <= LANE_MATCH_M, speed[best], np.nan)
    assert np.isfinite(want).sum() > 1000 and np.isnan(want).sum() > 500  # both cases are exercised
    np.testing.assert_array_equal(got, want)
