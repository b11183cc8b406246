"""Reactive agents: the recorded demand on map-matched routes, driven by SUMO's default models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import FRAME_S, Tracks, load_tracks
from hctrl_sumo.dataset.writer import tracks_from_rows
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.matching import LaneIndex, match_route
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.generate import routes_xml
from hctrl_sumo.sim.reactive import ReactiveTraffic, lane_index_for, plan_departures, routes_for
from hctrl_sumo.sim.replay import vehicle_id
from hctrl_sumo.sim.runner import run_reactive
from hctrl_sumo.sim.session import SumoSession


def _connected(index: LaneIndex, edges: tuple[str, ...]) -> bool:
    net = index.net
    return all(net.getEdge(b) in net.getEdge(a).getOutgoing() for a, b in zip(edges[:-1], edges[1:]))


def _check(report: dict, ratio: str = "travel_time_ratio") -> None:
    assert report["collisions"] == 0
    assert report["teleports"] == 0
    assert report["unmatched_tracks"] == 0
    assert report["arrived_on_time_share"] >= 0.95, report
    # SUMO's drivers take as long as the recorded ones did.
    assert 0.9 <= report[ratio]["median"] <= 1.1, report[ratio]


@pytest.fixture(scope="module")
def roundabout() -> tuple[Path, Path]:
    sc = load_scenario("roundabout")
    return network_for(sc.map_path).net, sc.track_file(0)


def test_matched_routes_are_connected_and_follow_the_track(roundabout: tuple[Path, Path]) -> None:
    net, rec = roundabout
    index = lane_index_for(net)
    tracks = load_tracks(rec)
    routes = routes_for(index, tracks)
    assert all(r is not None for r in routes.values())
    for tid, r in routes.items():
        assert r is not None and _connected(index, r.edges), (tid, r)
        s = tracks.track_rows(tid)
        n = s.stop - s.start
        # The whole track is matched: departure at its start, arrival at its end.
        assert r.depart_row <= 5 and r.arrival_row >= n - 6, (tid, r, n)


def test_a_lane_of_the_opposite_direction_never_matches(roundabout: tuple[Path, Path]) -> None:
    net, rec = roundabout
    index = lane_index_for(net)
    tracks = load_tracks(rec)
    tid = int(tracks.track_ids[0])
    s = tracks.track_rows(tid)
    forward = match_route(index, tracks.x[s], tracks.y[s], tracks.psi_rad[s], 4.5)
    backward = match_route(index, tracks.x[s], tracks.y[s], tracks.psi_rad[s] + np.pi, 4.5)
    assert forward is not None
    assert backward is None or not set(backward.edges) & set(forward.edges)


def test_vehicles_depart_at_their_recorded_pose_and_time(roundabout: tuple[Path, Path]) -> None:
    net, rec = roundabout
    tracks = load_tracks(rec)
    start = 600
    with SumoSession(net, begin=(start - 1) * 0.1) as sim:
        traffic = ReactiveTraffic(sim, tracks, net, start_frame=start)
        under_way = {int(t) for t in tracks.frame(start).track_id}
        starting = {d.track_id for d in traffic.departures.get(start, [])}
        assert under_way <= starting
        traffic.apply(start)
        sim.step()
        traffic.observe()
        fr = tracks.frame(start)
        inserted = [t for t in fr.track_id.tolist() if vehicle_id(t) in sim.vehicle_ids()]
        # A few in a tight queue wait for SUMO's insertion gap; none is dropped.
        pending = set(sim.pending_ids())
        assert all(vehicle_id(t) in pending for t in fr.track_id.tolist() if t not in inserted)
        assert len(inserted) >= 0.8 * len(fr)
        pose = sim.poses([vehicle_id(t) for t in inserted])
        from hctrl_sumo.sim.coords import front_to_centre

        k = np.searchsorted(fr.track_id, inserted)
        xc, yc = front_to_centre(pose[:, 0], pose[:, 1], pose[:, 2], fr.length[k])
        # On the lane centre line, where the recording put them (SUMO drives lane centres).
        assert np.median(np.hypot(xc - fr.x[k], yc - fr.y[k])) < 1.0
        # Each with the driver calibrated on its own track.
        v = sim.api.vehicle
        for t in inserted:
            drv = traffic.drivers[t]
            got = (v.getMaxSpeed(vehicle_id(t)), v.getSpeedFactor(vehicle_id(t)), v.getAccel(vehicle_id(t)),
                   v.getDecel(vehicle_id(t)))
            assert got == pytest.approx((drv.max_speed, drv.speed_factor, drv.accel, drv.decel))


def test_departures_of_a_later_start_leave_out_finished_tracks(roundabout: tuple[Path, Path]) -> None:
    net, rec = roundabout
    index = lane_index_for(net)
    tracks = load_tracks(rec)
    plan = plan_departures(tracks, index, routes_for(index, tracks), 1200)
    assert min(plan) == 1200
    ends = {int(t): int(tracks.frame_id[tracks.track_rows(int(t)).stop - 1]) for t in tracks.track_ids}
    assert all(ends[d.track_id] >= 1200 for ds in plan.values() for d in ds)


@pytest.mark.parametrize("scenario", ["roundabout", "intersection"])
@pytest.mark.parametrize("number", [0, 1, 2, 3])
def test_bundled_recordings_drive_without_collision_or_gridlock(scenario: str, number: int) -> None:
    sc = load_scenario(scenario)
    report = run_reactive(network_for(sc.map_path).net, load_tracks(sc.track_file(number))).as_dict()
    _check(report)


def test_real_sr_recording_drives_without_collision_or_gridlock(interaction_dir: Path) -> None:
    net = network_for(interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm")
    tracks = load_tracks(interaction_dir / "recorded_trackfiles" / "DR_USA_Roundabout_SR" / "vehicle_tracks_000.csv")
    report = run_reactive(net.net, tracks).as_dict()
    print("\nSR reactive:", report)
    assert report["vehicles"] == 128
    _check(report)
    _check(report, ratio="free_travel_time_ratio")
    # The people bound for exit 30021 queued on it, behind a head beyond the map, and crawled out of the recorded
    # area: held to the times they left, they take as long as the recorded ones did (not half as long, 0.53,
    # with the exit free), and the queue they make holds up the ring as the recorded one did.
    queued = report["routes"]["30007->30021"]
    assert report["held_at_exit"] >= 25 and queued["held_at_exit"] >= 15
    assert 0.9 <= queued["travel_time_ratio"]["median"] <= 1.1, queued


def _queue_leaving_the_map() -> tuple[Path, Tracks]:
    """Two cars on a straight 70 m lane of the bundled intersection: car 1 drives 8 m/s, then crawls, at 1.2 m/s,
    out of the recorded area 55 m down the lane (a queue whose head is beyond the map); car 2 drives the lane at
    8 m/s after it and is seen until the recording ends."""
    net = network_for(MAPS_DIR / "hctrl_intersection.osm").net
    lane = max((ln for e in lane_index_for(net).net.getEdges() for ln in e.getLanes()), key=lambda ln: ln.getLength())
    shape = np.array(lane.getShape())
    u = (shape[-1] - shape[0]) / np.linalg.norm(shape[-1] - shape[0])
    speeds = {1: (1, np.concatenate((np.full(50, 8.0), np.full(80, 1.2)))), 2: (160, np.full(60, 8.0))}
    rows = []
    for tid, (f0, v) in speeds.items():
        s = 5.0 + np.concatenate(([0.0], np.cumsum(v[:-1]) * FRAME_S))
        for k, (sk, vk) in enumerate(zip(s, v)):
            p = shape[0] + u * sk
            rows.append((tid, f0 + k, p[0], p[1], vk * u[0], vk * u[1], np.arctan2(u[1], u[0])))
    a = np.array(rows)
    n = a.shape[0]
    return net, tracks_from_rows("queue.csv", a[:, 0], a[:, 1], np.full(n, "car"), a[:, 2], a[:, 3], a[:, 4],
                                 a[:, 5], a[:, 6], np.full(n, 4.5), np.full(n, 1.8))


def test_a_car_that_crawled_out_of_the_recorded_area_leaves_when_it_did(tmp_path: Path) -> None:
    net, tracks = _queue_leaving_the_map()
    with SumoSession(net, begin=0.0) as sim:
        traffic = ReactiveTraffic(sim, tracks, net)
        for frame in range(1, 400):
            traffic.apply(frame)
            sim.step()
            traffic.observe()
        trips = traffic.trips()
    held = traffic.inserted["rec1"]
    assert held.exit_s == pytest.approx(130 * FRAME_S) and traffic.inserted["rec2"].exit_s is None
    # Free, SUMO's driver would be out 6 s early (50 m at 8 m/s); held, it leaves when the recorded car left.
    assert held.exit_s <= traffic.arrived_at["rec1"] <= held.exit_s + 0.5
    assert trips["held_at_exit"] == 1
    assert trips["travel_time_ratio"]["median"] == pytest.approx(1.0, abs=0.05)
    # A generated scenario's routes file holds it too, as plain SUMO runs it.
    routes = tmp_path / "queue.rou.xml"
    routes.write_text(routes_xml(list(traffic.inserted.values())))
    arrived: dict[str, float] = {}
    with SumoSession(net, begin=0.0, route_files=[routes]) as sim:
        while sim.time < 40.0:
            t = sim.step()
            arrived.update((v, t) for v in sim.arrived_ids())
    assert held.exit_s <= arrived["rec1"] <= held.exit_s + 0.5
    assert set(arrived) == {"rec1", "rec2"}


@pytest.mark.slow
def test_a_two_lane_roundabout_recording_drives_to_its_exits(tmp_path: Path) -> None:
    """Tracks that change between the ring's two lanes are matched without a detour round the ring, so the
    recorded demand reaches its exits in SUMO as it did in the recording."""
    from map_strategies import MapSpec

    from hctrl_sumo.sim.record import DemandSpec, record_traffic

    spec = MapSpec("roundabout", {"front": [10.0, 12.0, 10.0, 12.0], "between": [20.0, 18.0, 20.0, 18.0],
                                  "ring_lanes": 2, "width": 3.5, "yield_entries": True, "bypass": [False] * 4,
                                  "approach": 8.0})
    net = network_for(spec.write(tmp_path / "two_lane.osm")).net
    tracks = record_traffic(net, tmp_path / "vehicle_tracks_000.csv", seed=3, duration_s=180.0,
                            spec=DemandSpec(entry_flow_veh_h=(250.0, 500.0))).tracks
    index = lane_index_for(net)
    routes = routes_for(index, tracks)
    # No matched route passes an edge twice (a lap round the ring that the recorded car never drove).
    assert all(len(set(r.edges)) == len(r.edges) for r in routes.values() if r is not None)
    _check(run_reactive(net, tracks).as_dict())
