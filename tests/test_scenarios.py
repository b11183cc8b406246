"""Scenario specs, dataset layout, bundled recordings, generated SUMO scenarios and the CLI's replay commands."""

from __future__ import annotations

import json
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import sumolib

from hctrl_sumo.cli import main
from hctrl_sumo.dataset.scenario import bundled_names, load_scenario, track_file_name
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.errors import ScenarioError, TrackFileError
from hctrl_sumo.paths import MAPS_DIR, SCENARIOS_DIR
from hctrl_sumo.sim.drivers import LIMITS
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.record import record_scenario
from hctrl_sumo.sim.replay import run_replay
from hctrl_sumo.sim.session import SumoSession


def test_bundled_specs_load() -> None:
    assert bundled_names() == ["intersection", "roundabout"]
    for name in bundled_names():
        sc = load_scenario(name)
        assert sc.name == name and sc.map_path == (MAPS_DIR / f"hctrl_{name}.osm").resolve()
        assert sc.time_limit_s == 50.0
        assert set(sc.train).isdisjoint(sc.test)
        assert [p.name for p in sc.recordings("all")] == [track_file_name(k) for k in range(4)]
        assert sc.recordings("test") == [sc.recordings_dir / "vehicle_tracks_003.csv"]


def test_start_window_keeps_an_episode_inside_the_recording() -> None:
    sc = load_scenario("roundabout")
    tracks = load_tracks(sc.track_file(0))
    assert sc.start_window(tracks) == (1, 1900)
    assert sc.start_window(tracks, horizon_frames=2000) == (1, 400)
    with pytest.raises(ScenarioError, match="leave no start frame"):
        sc.start_window(tracks, horizon_frames=2400)


def test_a_single_recording_serves_both_splits_without_sharing_frames(interaction_dir: Path) -> None:
    from hctrl_sumo.dataset.scenario import SHARED_TEST_SHARE

    sc = load_scenario("DR_USA_Roundabout_SR", interaction_dir)
    assert sc.train == sc.test == (0,)
    tracks = load_tracks(sc.track_file(0))
    horizon = 500
    train_lo, train_hi = sc.start_window(tracks, horizon, "train")
    test_lo, test_hi = sc.start_window(tracks, horizon, "test")
    assert train_lo == tracks.first_frame and test_hi == tracks.last_frame - horizon
    assert train_hi + horizon <= test_lo  # the last training episode ends before the first test episode starts
    span = tracks.last_frame - tracks.first_frame
    assert test_lo - tracks.first_frame == pytest.approx((1 - SHARED_TEST_SHARE) * span, abs=1)
    assert sc.start_window(tracks, horizon) == (train_lo, test_hi)  # no split asked for: the whole recording
    with pytest.raises(ScenarioError, match="test part"):
        sc.start_window(tracks, int(SHARED_TEST_SHARE * span) + 10, "test")


def _spec(tmp_path: Path, body: str, name: str = "mine") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(body)
    return p


GOOD = """[scenario]
name = "mine"
map = "map.osm"
recordings = "rec"
train = [0]
test = [1]
start_frames = [1, 100]
"""


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (GOOD.replace('recordings = "rec"\n', ""), "scenario.recordings: missing required key"),
        (GOOD + "colour = 1\n", "unknown key 'colour'"),
        (GOOD.replace("[1, 100]", "[100, 1]"), "first 100 is after last 1"),
        (GOOD.replace("[1, 100]", "[0, 100]"), "scenario.start_frames: expected a value >= 1, got 0"),
        (GOOD.replace('name = "mine"', 'name = "other"'), "differs from the file name"),
        (GOOD + "[scenario.recording]\ncount = 0\n", "scenario.recording.count: expected a value >= 1"),
        ("[scenario\n", "not valid TOML"),
    ],
)
def test_malformed_spec_names_file_and_key(tmp_path: Path, body: str, message: str) -> None:
    p = _spec(tmp_path, body)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(p))
    assert str(p) in str(info.value) and message in str(info.value)


def test_unknown_scenario_lists_the_known_ones(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nowhere' \(bundled: intersection, roundabout"):
        load_scenario("nowhere")
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "A.osm").write_text("<osm/>")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'B' \(no maps/B.osm; maps there: A\)"):
        load_scenario("B", tmp_path)


def test_dataset_layout(interaction_dir: Path) -> None:
    sc = load_scenario("DR_USA_Roundabout_SR", interaction_dir)
    assert sc.map_path == interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm"
    assert sc.available() == (0,) and sc.train == sc.test == (0,)
    assert sc.recordings("train")[0].name == "vehicle_tracks_000.csv"
    assert sc.start_frames is None
    with pytest.raises(TrackFileError, match=r"vehicle_tracks_007.csv: track file not found \(scenario 'DR_USA_Roundabout_SR' has: 000\)"):
        sc.track_file(7)
    va = load_scenario("TC_BGR_Intersection_VA", interaction_dir)
    with pytest.raises(ScenarioError, match="no recordings"):
        va.recordings("train")


def test_dataset_split_puts_the_last_fifth_in_test(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "X.osm").write_text("<osm/>")
    rec = tmp_path / "recorded_trackfiles" / "X"
    rec.mkdir(parents=True)
    for k in range(6):
        (rec / track_file_name(k)).write_text("")
    sc = load_scenario("X", tmp_path)
    assert sc.train == (0, 1, 2, 3) and sc.test == (4, 5)


# -- bundled recordings --------------------------------------------------------------------------------------

def test_bundled_recordings_size_length_and_density() -> None:
    total = 0
    for name in bundled_names():
        sc = load_scenario(name)
        summary = json.loads((sc.recordings_dir / "recordings.json").read_text())
        assert summary["command"].startswith(f"hctrl scenarios record --scenario {name} ")
        # Recorded on the network's curve speeds, and the file says what changed since the first recordings.
        assert summary["lane_speeds"] == sc.recording.lane_speeds == "curve"
        assert list(sc.recording.changes) == summary["changes"] and summary["changes"]
        assert len(sc.recordings("all")) >= 4
        for path, info in zip(sc.recordings("all"), summary["recordings"]):
            tracks = load_tracks(path)
            total += path.stat().st_size
            assert info["file"] == path.name and info["bytes"] == path.stat().st_size
            assert tracks.last_frame - tracks.first_frame + 1 >= 2400  # at least four minutes
            # Car sizes as drawn for real cars, not one size for all.
            assert 4.0 < np.median(tracks.length) < 5.0 and np.std(tracks.length) > 0.2
            assert 1.6 <= tracks.width.min() and tracks.width.max() <= 2.2
            # Busy: vehicles in the junction area in most frames.
            assert info["vehicles_in_junction_area_per_frame"]["share_of_frames_with_any"] >= 0.8
            assert info["vehicles_in_junction_area_per_frame"]["mean"] >= 2.0
    assert total < 18e6  # slower on curves, vehicles stay longer in the recorded area: 16.4 MB


def test_recording_command_reproduces_a_bundled_file(tmp_path: Path) -> None:
    summary = record_scenario("roundabout", count=1, out_dir=tmp_path)
    made = tmp_path / "vehicle_tracks_000.csv"
    assert made.read_bytes() == (SCENARIOS_DIR / "roundabout" / "vehicle_tracks_000.csv").read_bytes()
    assert summary["recordings"][0]["seed"] == 100


@pytest.mark.parametrize("scenario", ["roundabout", "intersection"])
@pytest.mark.parametrize("number", [0, 1, 2, 3])
def test_bundled_recordings_replay_faithfully(scenario: str, number: int) -> None:
    sc = load_scenario(scenario)
    report = run_replay(str(network_for(sc.map_path).net), load_tracks(sc.track_file(number)))
    assert report.missing_vehicle_frames == 0
    assert report.position_error_m["median"] <= 0.05 and report.position_error_m["max"] <= 0.3
    assert report.extra["off_network_vehicle_frames"] == 0


# -- generated SUMO scenario ---------------------------------------------------------------------------------

def test_generated_scenario_runs_in_sumo(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "gen"
    assert main(["scenarios", "generate", "--scenario", "roundabout", "--track-file", "2", "--out", str(out)]) == 0
    assert "sumo -c" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["roundabout.net.xml", "roundabout.rou.xml", "roundabout.sumocfg"]
    vehicles = ET.parse(out / "roundabout.rou.xml").getroot().findall("vehicle")
    tracks = load_tracks(SCENARIOS_DIR / "roundabout" / "vehicle_tracks_002.csv")
    assert len(vehicles) == tracks.track_ids.shape[0]
    departs = [float(v.get("depart")) for v in vehicles]
    assert departs == sorted(departs) and departs[0] == pytest.approx(0.1)
    # Each vehicle's type carries its driver calibrated on its own track, within the documented limits.
    types = {t.get("id"): t for t in ET.parse(out / "roundabout.rou.xml").getroot().findall("vType")}
    assert len(types) == len(vehicles)
    for v in vehicles:
        vtype = types[v.get("type")]
        assert vtype.get("speedDev") == "0"
        for key, (lo, hi) in LIMITS.items():
            assert lo <= float(vtype.get(key)) <= hi, (v.get("id"), key)
    assert len({types[v.get("type")].get("maxSpeed") for v in vehicles}) > len(vehicles) / 4
    tripinfo = tmp_path / "trips.xml"
    run = subprocess.run(
        [sumolib.checkBinary("sumo"), "-c", str(out / "roundabout.sumocfg"), "--end", "40",
         "--tripinfo-output", str(tripinfo)],
        capture_output=True, text=True, timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "Error" not in run.stderr
    trips = ET.parse(tripinfo).getroot().findall("tripinfo")
    assert len(trips) >= 5  # vehicles completed their routes in 400 steps


def _options(command: list[str]) -> dict[str, str]:
    """``--name value`` pairs of a SUMO command line (binary first)."""
    return {name.removeprefix("--"): value for name, value in zip(command[1::2], command[2::2])}


def test_generated_sumocfg_holds_the_sessions_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The .sumocfg once written by hand lacked --time-to-teleport.disconnected and --no-warnings; SUMO now
    writes it from the command line a SumoSession on the same files runs."""
    out = tmp_path / "gen"
    assert main(["scenarios", "generate", "--scenario", "intersection", "--seed", "7", "--out", str(out),
                 "--json"]) == 0
    g = json.loads(capsys.readouterr().out)
    assert Path(g["config"]) == out / "intersection.sumocfg" and g["vehicles"] > 0
    written = {el.tag: el.get("value") for section in ET.parse(g["config"]).getroot() for el in section}
    session = SumoSession("intersection.net.xml", seed=7, route_files=["intersection.rou.xml"], begin=g["begin_s"])
    expected = {**_options(session.command()), "end": repr(g["end_s"])}
    assert written == expected
    assert written["time-to-teleport.disconnected"] == "-1" and written["no-warnings"] == "true"


# -- CLI -----------------------------------------------------------------------------------------------------

def test_cli_replay_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "--scenario", "intersection", "--track-file", "1", "--frames", "100:400", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == 301 and out["missing_vehicle_frames"] == 0
    for key in ("vehicles", "position_error_m", "collisions", "sim_steps_per_s", "bare_sumo_steps_per_s"):
        assert key in out
    assert main(["replay", "--scenario", "intersection", "--track-file", "1", "--frames", "100:200",
                 "--agents", "reactive", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["agents"] == "reactive" and out["collisions"] == 0
    # Arrivals and travel-time ratios per route (ENTRY->EXIT), adding up to the totals.
    routes = out["routes"]
    assert len(routes) >= 2 and all("->" in name for name in routes)
    for key in ("vehicles", "arrived", "arrived_on_time"):
        assert sum(r[key] for r in routes.values()) == out[key]
    ratio = out["travel_time_ratio"]
    assert ratio["vehicles"] == sum(r["travel_time_ratio"]["vehicles"] for r in routes.values()) > 0
    assert 0 < ratio["p10"] <= ratio["median"] <= ratio["p90"]
    assert main(["replay", "--scenario", "intersection", "--track-file", "1", "--frames", "100:200",
                 "--agents", "reactive"]) == 0
    text = capsys.readouterr().out
    assert f"route {next(iter(routes))}: " in text and "travel-time ratio median" in text


@pytest.fixture()
def bad_dataset(tmp_path: Path) -> Path:
    root = tmp_path / "data"
    (root / "maps").mkdir(parents=True)
    shutil.copy(MAPS_DIR / "hctrl_intersection.osm", root / "maps" / "X.osm")
    rec = root / "recorded_trackfiles" / "X"
    rec.mkdir(parents=True)
    good = (SCENARIOS_DIR / "intersection" / "vehicle_tracks_000.csv").read_text().splitlines()
    (rec / "vehicle_tracks_000.csv").write_text("\n".join(good[:50]) + "\n")
    broken = good[:10] + [good[10].replace(",car,", ",car,oops,", 1).rsplit(",", 1)[0]] + good[11:50]
    (rec / "vehicle_tracks_001.csv").write_text("\n".join(broken) + "\n")
    return root


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "nowhere", "--track-file", "0"], "unknown scenario 'nowhere'"),
        (["--scenario", "roundabout", "--track-file", "9"], "vehicle_tracks_009.csv: track file not found"),
        (["--scenario", "X", "--track-file", "1", "--dataset-dir", "{data}"], "vehicle_tracks_001.csv: line 11, column x"),
        (["--scenario", "X", "--track-file", "0", "--dataset-dir", "{data}", "--frames", "1:9999"], "frames 1:9999 out of range"),
        (["--scenario", "roundabout", "--track-file", "0", "--frames", "10-20"], "expected FIRST:LAST"),
        (["--scenario", "X", "--track-file", "0", "--dataset-dir", "{data}/missing"], "dataset folder not found"),
    ],
)
def test_cli_bad_input_is_one_line_and_status_2(
    argv: list[str], message: str, bad_dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [a.replace("{data}", str(bad_dataset)) for a in argv]
    try:
        code = main(["replay", *args, "--json"])
    except SystemExit as exc:  # argparse errors exit from inside parse_args
        code = int(exc.code)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err, err
