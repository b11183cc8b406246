"""Replay of recorded vehicles in SUMO (moveToXY): fidelity on a synthetic and on the real SR recording."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import sumolib

from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.record import DemandSpec, record_traffic
from hctrl_sumo.sim.replay import ReplayTraffic, run_replay, vehicle_id
from hctrl_sumo.sim.session import SumoSession


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 2x2 grid with 60 m roads attached at its edge, and one minute of SUMO traffic recorded on it."""
    d = tmp_path_factory.mktemp("grid")
    net = d / "grid.net.xml"
    subprocess.run(
        [sumolib.checkBinary("netgenerate"), "--grid", "--grid.number", "2", "--grid.length", "100",
         "--grid.attach-length", "60", "--no-turnarounds", "true", "-o", str(net)],
        check=True, capture_output=True,
    )
    rec = d / "vehicle_tracks_000.csv"
    record_traffic(net, rec, seed=5, duration_s=60.0, spec=DemandSpec(warmup_s=20.0))
    return net, rec


def test_replay_reproduces_a_recording(grid: tuple[Path, Path]) -> None:
    net, rec = grid
    tracks = load_tracks(rec)
    report = run_replay(str(net), tracks)
    assert report.frames == 600
    assert report.vehicles == tracks.track_ids.shape[0]
    assert report.missing_vehicle_frames == 0
    assert report.position_error_m["median"] <= 0.05 and report.position_error_m["max"] <= 0.3
    assert report.extra["off_network_vehicle_frames"] == 0
    assert report.sim_steps_per_s > 0 and report.bare_sumo_steps_per_s > report.sim_steps_per_s


def test_vehicles_enter_and_leave_with_their_track(grid: tuple[Path, Path]) -> None:
    net, rec = grid
    tracks = load_tracks(rec)
    tid = int(tracks.track_ids[len(tracks.track_ids) // 2])
    rows = tracks.track_rows(tid)
    first, last = int(tracks.frame_id[rows.start]), int(tracks.frame_id[rows.stop - 1])
    with SumoSession(net, begin=(first - 2) * 0.1) as sim:
        traffic = ReplayTraffic(sim, tracks, exclude=[int(tracks.track_ids[0])])
        for frame in range(first - 1, last + 2):
            traffic.apply(frame)
            sim.step()
            assert sim.time == pytest.approx(frame * 0.1)
            present = vehicle_id(tid) in sim.vehicle_ids()
            assert present == (first <= frame <= last), frame
            assert vehicle_id(int(tracks.track_ids[0])) not in sim.vehicle_ids()
            if present:
                x, y, _, speed = sim.poses([vehicle_id(tid)])[0]
                r = rows.start + frame - first
                assert speed == pytest.approx(np.hypot(tracks.vx[r], tracks.vy[r]), abs=1e-3)
                err, missing = traffic.position_errors(frame)
                assert missing == 0 and err.max() <= 1e-6


def test_frames_out_of_range(grid: tuple[Path, Path]) -> None:
    net, rec = grid
    with pytest.raises(SimulationError, match=r"frames 500:700 out of range \(the recording has frames 1:600\)"):
        run_replay(str(net), load_tracks(rec), frames=(500, 700))


def test_real_sr_recording_replays_faithfully(interaction_dir: Path) -> None:
    net = network_for(interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm")
    tracks = load_tracks(interaction_dir / "recorded_trackfiles" / "DR_USA_Roundabout_SR" / "vehicle_tracks_000.csv")
    report = run_replay(str(net.net), tracks)
    print("\nSR replay:", report.as_dict())
    assert report.frames == 3008 and report.vehicles == 128
    assert report.missing_vehicle_frames == 0
    assert report.position_error_m["median"] <= 0.05 and report.position_error_m["max"] <= 0.3
    # Nearly all recorded vehicle-frames sit on a SUMO lane, where SUMO's drivers see them.
    assert report.extra["off_network_vehicle_frames"] <= 0.02 * len(tracks)


def test_pedestrian_file_is_replayed_alongside(grid: tuple[Path, Path], tmp_path: Path) -> None:
    from hctrl_sumo.dataset.writer import tracks_from_rows, write_tracks

    net, rec = grid
    tracks = load_tracks(rec)
    f = np.arange(10, 200)
    x = 20.0 + 0.12 * (f - 10)  # 1.2 m/s along the first road
    ped = tracks_from_rows(tmp_path / "pedestrian_tracks_000.csv", np.full(f.shape, 3), f,
                           np.array(["pedestrian/bicycle"] * f.size), x, np.full(f.shape, -6.0),
                           np.full(f.shape, 1.2), np.zeros(f.shape), np.zeros(f.shape), np.full(f.shape, 0.5),
                           np.full(f.shape, 0.5), kind="pedestrian")
    write_tracks(ped.path, ped)
    ped = load_tracks(ped.path)
    alone = run_replay(str(net), tracks, frames=(1, 300))
    both = run_replay(str(net), tracks, frames=(1, 300), pedestrians=ped)
    assert both.vehicles == alone.vehicles + 1
    assert both.missing_vehicle_frames == 0 and both.position_error_m["max"] <= 0.3
    with SumoSession(net) as sim:
        from hctrl_sumo.sim.replay import ReplayTraffic as RT

        walkers = RT(sim, ped)
        for frame in range(1, 12):
            walkers.apply(frame)
            sim.step()
        assert sim.api.vehicle.getVehicleClass("ped3") == "bicycle"
        assert sim.poses(["ped3"])[0, 3] == pytest.approx(1.2)
