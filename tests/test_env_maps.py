"""The coordinator env on every map the converter accepts: the highway-env road keeps every SUMO lane, however
short, and an episode runs on each real map (with a recording made on it by SUMO's drivers where the dataset
folder has none). An unexpected error inside an environment's process reaches the parent as one line."""

from __future__ import annotations

import functools
import math
import os
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import sumolib
from gymnasium.utils.env_checker import check_env
from highway_env.road.lane import LineType, PolyLane, StraightLane
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from map_strategies import TWO_LANE_RING_WITH_BYPASSES, MapSpec, intersections, ramps, roundabouts

import hctrl_sumo.envs  # noqa: F401  (registers the ids)
from hctrl_sumo.agents.env_factory import SubprocessEnv
from hctrl_sumo.envs.road import SPLINE_SAMPLE_DISTANCE, lane_centreline, lane_from_shape, road_network_from_net
from hctrl_sumo.errors import EnvironmentCrash
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.record import DemandSpec, record_traffic

NONE2 = (LineType.NONE, LineType.NONE)


def _sumo_lanes(net_xml: Path) -> list[sumolib.net.lane.Lane]:
    net = sumolib.net.readNet(str(net_xml), withInternal=True)
    return [lane for edge in net.getEdges(withInternal=True) if edge.getFunction() in ("", "internal")
            for lane in edge.getLanes()]


def _real_maps() -> list[Path]:
    folder = os.environ.get("HCTRL_INTERACTION_DIR")
    if not folder or not (Path(folder) / "maps").is_dir():
        return []
    return sorted((Path(folder) / "maps").glob("*.osm"))


@pytest.mark.parametrize("length", [0.05, 0.3, 0.99, 1.0, 5.0])
def test_a_lane_of_any_length_becomes_a_highway_env_lane(length):
    xy = np.array([[10.0, 20.0], [10.0 + length, 20.0]])
    lane = lane_from_shape(xy, 3.2, NONE2, 8.0)
    assert isinstance(lane, StraightLane if length < SPLINE_SAMPLE_DISTANCE else PolyLane)
    assert lane.length == pytest.approx(length, abs=1e-9)
    assert np.allclose(lane.position(0.0, 0.0), xy[0]) and np.allclose(lane.position(lane.length, 0.0), xy[-1])
    if isinstance(lane, StraightLane):  # (a PolyLane's width is highway-env's: at least its 4 m default)
        assert lane.width_at(0.0) == pytest.approx(3.2)


def test_a_curve_whose_inner_edge_is_shorter_than_the_sampling_distance_is_a_lane():
    # centre 1.2 m long on a 1.5 m radius: its inner boundary (half a 3.2 m lane inside) is far under 1 m
    angles = np.linspace(0.0, 1.2 / 1.5, 6)
    xy = np.column_stack([1.5 * np.cos(angles), 1.5 * np.sin(angles)])
    lane = lane_from_shape(xy, 3.2, NONE2, 8.0)
    assert lane.length == pytest.approx(float(np.linalg.norm(xy[-1] - xy[0])), abs=1e-9)


def _assert_every_lane_kept(net_xml: Path) -> None:
    lanes = _sumo_lanes(net_xml)
    road = road_network_from_net(net_xml)
    kept = road.lanes_list()
    assert len(kept) == len(lanes)
    # each SUMO lane's first point is the start of a highway-env lane
    starts = np.array([lane.position(0.0, 0.0) for lane in kept])
    for lane in lanes:
        p = np.asarray(lane.getShape()[0])
        assert float(np.min(np.linalg.norm(starts - p, axis=1))) < 1e-6, lane.getID()


@pytest.mark.parametrize("osm", sorted(MAPS_DIR.glob("*.osm")), ids=lambda p: p.stem)
def test_the_road_keeps_every_lane_of_the_bundled_maps(osm):
    _assert_every_lane_kept(Path(network_for(osm).net))


def test_a_lane_of_a_single_point_is_a_short_segment_along_the_traffic():
    # SUMO writes 0.1 m internal lanes of one repeated point where two edges meet end to end
    net_xml = Path(network_for(MAPS_DIR / "hctrl_roundabout.osm").net)
    points = [lane for lane in _sumo_lanes(net_xml) if len({tuple(p) for p in lane.getShape()}) == 1]
    assert points, "the bundled roundabout has lanes of a single point"
    for lane in points:
        xy = lane_centreline(lane)
        incoming = np.asarray(lane.getIncoming()[0].getShape())
        d_in = incoming[-1] - incoming[-2]
        d = xy[1] - xy[0]
        cos = float(d @ d_in) / (np.linalg.norm(d) * np.linalg.norm(d_in))
        assert cos > 0.99 and np.linalg.norm(d) == pytest.approx(0.1)


def _record_on(osm: Path, tracks: Path, duration_s: float = 100.0) -> None:
    """A recording of SUMO's drivers on the converted network of ``osm`` (after 30 s of warm-up)."""
    tracks.mkdir(parents=True)
    record_traffic(network_for(osm).net, tracks / "vehicle_tracks_000.csv", seed=3, duration_s=duration_s,
                   spec=DemandSpec(warmup_s=30.0))


def _run_episode(config: dict) -> None:
    """The gymnasium checker passes, and an episode runs to its end with finite observations and rewards."""
    env = gym.make("hctrl/INTERACTION-v0", config=config, render_mode="rgb_array")
    try:
        _assert_every_lane_kept(Path(env.unwrapped._world.network.net))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env.unwrapped)
        env.reset(seed=1)
        steps = 0
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(6)
            assert np.all(np.isfinite(obs)) and math.isfinite(reward)
            done = terminated or truncated
            steps += 1
        assert steps >= 1
        frame = env.render()
        assert frame.ndim == 3 and frame.std() > 0  # the map is drawn
    finally:
        env.close()


def _dataset_with_recording(osm: Path, tmp: Path) -> Path:
    """A dataset folder for ``osm``: its real recordings where the folder has any, else one made by SUMO's
    drivers on its converted network (100 s after 30 s of warm-up)."""
    name = osm.stem
    real = osm.parent.parent / "recorded_trackfiles" / name
    root = tmp / "dataset"
    (root / "maps").mkdir(parents=True)
    (root / "maps" / osm.name).symlink_to(osm)
    tracks = root / "recorded_trackfiles" / name
    if sorted(real.glob("vehicle_tracks_*.csv")):
        tracks.parent.mkdir(parents=True)
        tracks.symlink_to(real, target_is_directory=True)
    else:
        _record_on(root / "maps" / osm.name, tracks)
    return root


@pytest.mark.parametrize("osm", _real_maps(), ids=lambda p: p.stem)
def test_an_episode_runs_on_every_real_map(osm, tmp_path, interaction_dir):
    root = _dataset_with_recording(osm, tmp_path)
    _run_episode({"scenario": osm.stem, "dataset_dir": str(root), "duration": 6.0})


@pytest.mark.slow
@settings(deadline=None, max_examples=4, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(spec=st.one_of(roundabouts(), intersections(), ramps()))
@example(spec=TWO_LANE_RING_WITH_BYPASSES)
def test_an_episode_runs_on_generated_maps(spec: MapSpec) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        (root / "maps").mkdir()
        osm = spec.write(root / "maps" / f"generated_{spec.kind}.osm")
        _record_on(osm, root / "recorded_trackfiles" / osm.stem, duration_s=40.0)
        _run_episode({"scenario": osm.stem, "dataset_dir": str(root), "duration": 6.0})


def _broken_env() -> gym.Env:
    raise ValueError("a bug\nover two lines")


def test_a_bug_in_the_child_reaches_the_parent_as_one_line_and_the_child_prints_nothing(capfd):
    with pytest.raises(EnvironmentCrash) as caught:
        SubprocessEnv(functools.partial(_broken_env))
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith("environment process failed: ValueError: a bug over two lines (at test_env_maps.py:")
    assert "_broken_env" in message and "Traceback" in caught.value.child_traceback
    assert capfd.readouterr().err == ""
