"""Scenario specs that name a scenario of a dataset folder (the paper's protocol), and leave-one-recording-out."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

import hctrl_sumo.envs  # noqa: F401  (registers the env ids)
from hctrl_sumo.cli import main
from hctrl_sumo.dataset.scenario import (DatasetScenarioSpec, bundled_names, dataset_spec_names, load_scenario,
                                         read_spec_file, track_file_name)
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.errors import ScenarioError
from hctrl_sumo.paths import SCENARIOS_DIR

SR = "DR_USA_Roundabout_SR"


def _dataset(root: Path, name: str = SR, numbers: tuple[int, ...] = (0, 1, 2, 3, 4)) -> Path:
    """A folder in the dataset's layout: a map and (empty) track files; enough to resolve a scenario."""
    (root / "maps").mkdir(parents=True)
    (root / "maps" / f"{name}.osm").write_text("<osm/>")
    rec = root / "recorded_trackfiles" / name
    rec.mkdir(parents=True)
    for k in numbers:
        (rec / track_file_name(k)).write_text("")
    return root


def _spec(tmp_path: Path, body: str, name: str = "mine") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(f'[scenario]\nname = "{name}"\n{body}')
    return p


def test_shipped_paper_specs_have_the_papers_windows(tmp_path: Path) -> None:
    assert bundled_names() == ["intersection", "roundabout"] and dataset_spec_names() == ["sr_paper", "va_paper"]
    sr, va = read_spec_file(SCENARIOS_DIR / "sr_paper.toml"), read_spec_file(SCENARIOS_DIR / "va_paper.toml")
    assert isinstance(sr, DatasetScenarioSpec)
    assert (sr.dataset_scenario, sr.start_frames, sr.time_limit_s) == (SR, (100, 400), 50.0)
    assert (va.dataset_scenario, va.start_frames, va.time_limit_s) == ("TC_BGR_Intersection_VA", (600, 900), 50.0)
    root = _dataset(tmp_path / "data")
    sc = load_scenario("sr_paper", root)
    assert sc.name == "sr_paper" and sc.map_path == root / "maps" / f"{SR}.osm"
    assert (sc.train, sc.test, sc.start_frames) == ((0, 1, 2, 3), (4,), (100, 400))  # the folder's split
    assert load_scenario(str(SCENARIOS_DIR / "sr_paper.toml"), root) == sc


def test_recordings_named_in_the_spec_and_the_rest_for_the_other_split(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "data")
    both = load_scenario(str(_spec(tmp_path, f'dataset_scenario = "{SR}"\ntrain = [0, 2]\ntest = [3]\n')), root)
    assert (both.train, both.test, both.start_frames) == ((0, 2), (3,), None)
    only_test = load_scenario(str(_spec(tmp_path, f'dataset_scenario = "{SR}"\ntest = [1]\n')), root)
    assert (only_test.train, only_test.test) == ((0, 2, 3, 4), (1,))
    only_train = load_scenario(str(_spec(tmp_path, f'dataset_scenario = "{SR}"\ntrain = [1]\n')), root)
    assert (only_train.train, only_train.test) == ((1,), (0, 2, 3, 4))


def test_leave_one_recording_out(tmp_path: Path) -> None:
    sc = load_scenario("sr_paper", _dataset(tmp_path / "data"))
    for k in range(5):
        fold = sc.fold(k)
        assert fold.test == (k,) and fold.train == tuple(n for n in range(5) if n != k)
        assert fold.start_frames == (100, 400)
    with pytest.raises(ScenarioError, match=r"fold 7: scenario 'sr_paper' has no recording 007 \(it has: 000, 001"):
        sc.fold(7)
    single = load_scenario(SR, _dataset(tmp_path / "one", numbers=(0,)))
    with pytest.raises(ScenarioError, match="has only recording 000; leave-one-recording-out needs two or more"):
        single.fold(0)
    bundled = load_scenario("intersection").fold(1)
    assert (bundled.train, bundled.test) == ((0, 2, 3), (1,))


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (f'dataset_scenario = "{SR}"\ntrain = [0, 9]\n', "scenario.train: no recording 009 in"),
        (f'dataset_scenario = "{SR}"\ntrain = [0, 1, 2, 3, 4]\n', "scenario.test: no recording of"),
        (f'dataset_scenario = "{SR}"\nstart_frames = [400, 100]\n', "first 400 is after last 100"),
        (f'dataset_scenario = "{SR}"\nmap = "x.osm"\n', "unknown key 'map'"),
        (f'dataset_scenario = "{SR}"\ntest = []\n', "scenario.test: expected at least one value"),
        ('dataset_scenario = 3\n', "scenario.dataset_scenario: expected a string, got 3"),
        ("start_frames = [1, 2]\n", "scenario.map: missing required key (or scenario.dataset_scenario"),
        ('dataset_scenario = "Nowhere"\n', "unknown scenario 'Nowhere' (no maps/Nowhere.osm; maps there: " + SR),
    ],
)
def test_malformed_dataset_spec_names_file_and_key(tmp_path: Path, body: str, message: str) -> None:
    p = _spec(tmp_path, body)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(p), _dataset(tmp_path / "data"))
    assert message in str(info.value) and "\n" not in str(info.value)
    if "Nowhere" not in body:
        assert str(p) in str(info.value)


def test_cli_refuses_a_dataset_spec_without_the_folder_and_a_fold_it_does_not_have(tmp_path: Path, capsys) -> None:
    out = tmp_path / "e"
    rc = main(["evaluate", "--scenario", "sr_paper", "--policies", "cilqr:9", "--out", str(out)])
    assert (rc, capsys.readouterr().err) == (
        2, "hctrl: error: scenario 'sr_paper' is a spec of an INTERACTION dataset scenario; pass --dataset-dir\n")
    root = _dataset(tmp_path / "data", numbers=(0, 2))
    for command in (["evaluate", "--policies", "cilqr:9"], ["train", "--timesteps", "10"]):
        rc = main([*command, "--scenario", "sr_paper", "--dataset-dir", str(root), "--fold", "1", "--out", str(out)])
        assert (rc, capsys.readouterr().err) == (
            2, "hctrl: error: fold 1: scenario 'sr_paper' has no recording 001 (it has: 000, 002)\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:9", "--fold", "-1", "--out", str(out)])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.endswith("argument --fold: fold must be at least 0, got -1\n")
    assert not out.exists()


# ---- the real SR recordings 000 and 002 (HCTRL_INTERACTION_SR_DIR) ----

def test_paper_protocol_on_two_real_sr_recordings_both_ways(interaction_sr_dir: Path) -> None:
    sc = load_scenario("sr_paper", interaction_sr_dir)
    assert sc.available() == (0, 2) and (sc.train, sc.test) == ((0,), (2,))
    for test in (0, 2):
        fold = sc.fold(test)
        train = 2 - test
        assert (fold.train, fold.test) == ((train,), (test,))
        for split, number in (("train", train), ("test", test)):
            tracks = load_tracks(fold.recordings(split)[0])
            assert fold.recordings(split)[0].name == track_file_name(number)
            assert fold.start_window(tracks, 500, split) == (100, 400)  # no sharing: the paper's window as is


def test_env_on_a_fold_draws_its_test_episodes_from_that_recording(interaction_sr_dir: Path) -> None:
    seen = {}
    for fold in (0, 2):
        env = gym.make("hctrl/INTERACTION-v0", config={"scenario": "sr_paper", "dataset_dir": str(interaction_sr_dir),
                                                       "fold": fold, "split": "test", "duration": 2.0})
        try:
            for seed in (0, 1):
                _, info = env.reset(seed=seed)
                assert info["recording"] == track_file_name(fold) and 100 <= info["start_frame"] <= 400
                seen[fold, seed] = info["start_frame"]
        finally:
            env.close()
    # the same seeds on the other recording: the same draws of the window (the window does not depend on it)
    assert [seen[0, s] for s in (0, 1)] == [seen[2, s] for s in (0, 1)]


def test_evaluate_cli_on_a_real_fold_journals_it(interaction_sr_dir: Path, tmp_path: Path, capsys) -> None:
    config = tmp_path / "short.toml"
    config.write_text("duration = 3.0\n")
    out = tmp_path / "e"
    rc = main(["evaluate", "--scenario", "sr_paper", "--dataset-dir", str(interaction_sr_dir), "--fold", "0",
               "--policies", "cilqr:9", "--episodes", "1", "--env-config", str(config), "--out", str(out),
               "--json", "--no-progress", "--jobs", "1"])
    printed = json.loads(capsys.readouterr().out)
    assert rc == 0 and printed["fold"] == 0 and printed["scenario"] == "sr_paper"
    assert printed["policies"]["cilqr:9"]["episodes"] == 1
