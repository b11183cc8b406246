"""Track-to-route matching runs once per recording and network: the routes are kept on disk beside the network,
keyed by the recording's rows, the network file and the matching code, and read back bit for bit."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.sim.matching import LaneIndex, match_recording, matched_routes, routes_cache_file
from hctrl_sumo.sim.network import network_for


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    sc = load_scenario("roundabout")
    folder = tmp_path_factory.mktemp("net")
    net = Path(shutil.copy(network_for(sc.map_path).net, folder))
    tracks = load_tracks(sc.track_file(0))
    # the first few tracks keep the test short; matching is per track
    keep = tracks.track_id <= tracks.track_ids[5]
    cols = {f.name: getattr(tracks, f.name)[keep] for f in dataclasses.fields(tracks) if f.init and f.name not in ("path", "kind")}
    return LaneIndex.from_file(net), type(tracks)(tracks.path, tracks.kind, **cols)


def test_routes_are_written_beside_the_network_and_read_back_exactly(recording):
    index, tracks = recording
    path = routes_cache_file(index, tracks)
    assert path.parent == Path(index.net_file).parent / "routes"
    path.unlink(missing_ok=True)
    fresh = matched_routes(index, tracks)
    assert path.is_file()
    assert fresh == match_recording(index, tracks)
    assert matched_routes(index, tracks) == fresh  # read from the file: same edges, rows and float positions
    assert not list(path.parent.glob("*.tmp"))


def test_the_file_is_what_later_calls_read(recording):
    index, tracks = recording
    path = routes_cache_file(index, tracks)
    matched_routes(index, tracks)
    stored = json.loads(path.read_text())
    tid = next(iter(stored))
    stored[tid] = None
    path.write_text(json.dumps(stored))
    assert matched_routes(index, tracks)[int(tid)] is None
    path.write_text("{not json")  # a damaged entry is matched again and replaced
    assert matched_routes(index, tracks) == match_recording(index, tracks)
    assert json.loads(path.read_text())[tid] is not None


def test_other_rows_or_another_network_get_another_entry(recording, tmp_path):
    index, tracks = recording
    cols = {f.name: getattr(tracks, f.name) for f in dataclasses.fields(tracks) if f.init and f.name not in ("path", "kind")}
    cols["x"] = cols["x"] + 0.01
    moved = type(tracks)(tracks.path, tracks.kind, **cols)
    assert routes_cache_file(index, moved) != routes_cache_file(index, tracks)
    net = Path(index.net_file)
    other = tmp_path / net.name
    other.write_bytes(net.read_bytes().replace(b"<net ", b"<net  ", 1))
    assert routes_cache_file(LaneIndex.from_file(other), tracks).name != routes_cache_file(index, tracks).name


@pytest.mark.slow
def test_an_episode_matches_its_recording_at_reset_not_in_a_step(tmp_path, monkeypatch):
    import warnings

    import gymnasium as gym

    import hctrl_sumo.envs  # noqa: F401  (registers the ids)

    monkeypatch.setenv("HCTRL_CACHE_DIR", str(tmp_path))  # a fresh network folder, with no routes yet
    warnings.simplefilter("ignore")
    env = gym.make("hctrl/Roundabout-v0").unwrapped
    try:
        env.reset(seed=0)
        tracks = env.traffic.tracks
        nets = list(tmp_path.glob("networks/*/*.net.xml"))
        assert len(nets) == 1
        path = routes_cache_file(LaneIndex.from_file(nets[0]), tracks)
        assert path.parent.parent == nets[0].parent
        assert len(json.loads(path.read_text())) == len(tracks.track_ids)  # every track of this episode's recording
    finally:
        env.close()
