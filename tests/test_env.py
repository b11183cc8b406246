"""The coordinator environment: API checks, determinism, episode starts and ends, replay fidelity, rendering."""

from __future__ import annotations

import functools
import math
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import hctrl_sumo.envs  # noqa: F401  (registers the ids)
from hctrl_sumo.agents.env_factory import SubprocessEnv, forkserver_preload, make_env
from hctrl_sumo.envs.coordinator import CoordinatorEnv
from hctrl_sumo.errors import ConfigError, ScenarioError, SpecError
from hctrl_sumo.paths import SCENARIOS_DIR
from hctrl_sumo.sim.collision import overlaps


def sr_config(interaction_dir, **extra):
    return {"scenario": "DR_USA_Roundabout_SR", "dataset_dir": str(interaction_dir), **extra}


def bundled(name: str) -> None:
    if not (SCENARIOS_DIR / f"{name}.toml").is_file():
        pytest.fail(f"bundled scenario {name} is missing")


def run_episode(env, seed, action=5, max_steps=100):
    obs, info = env.reset(seed=seed)
    trace = [(obs.copy(), 0.0, info)]
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((obs.copy(), reward, info))
        if terminated or truncated:
            break
    return trace


def assert_same_trace(a, b):
    assert len(a) == len(b)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        assert np.array_equal(oa, ob)
        assert ra == rb
        assert ia.keys() == ib.keys()
        for key in ia:
            va, vb = ia[key], ib[key]
            if key == "substeps":
                assert all(np.array_equal(va[k], vb[k]) for k in va)
            elif isinstance(va, np.ndarray):
                assert np.array_equal(va, vb)
            else:
                assert va == vb, key


@pytest.mark.parametrize("env_id", ["hctrl/Roundabout-v0", "hctrl/Intersection-v0"])
def test_bundled_envs_pass_both_checkers(env_id):
    bundled(env_id.split("/")[1].split("-")[0].lower())
    env = gym.make(env_id, config={"duration": 5.0}, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    env.close()


def test_interaction_env_passes_both_checkers(interaction_dir):
    env = gym.make("hctrl/INTERACTION-v0", config=sr_config(interaction_dir, duration=5.0), render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("agents", ["replay", "reactive"])
def test_same_seed_same_episode_bit_for_bit(interaction_dir, agents):
    env = CoordinatorEnv(sr_config(interaction_dir, agents=agents, duration=8.0))
    first = run_episode(env, seed=11, action=6)
    run_episode(env, seed=3, action=2)  # something else in between
    again = run_episode(env, seed=11, action=6)
    env.close()
    assert_same_trace(first, again)
    assert len(first) > 2


@pytest.mark.slow
def test_hundred_episodes_start_clear_end_with_a_reason_and_replay_stays_faithful(interaction_dir):
    env = CoordinatorEnv(sr_config(interaction_dir, duration=6.0))
    reasons = set()
    worst_error = 0.0
    for seed in range(100):
        obs, info = env.reset(seed=seed)
        x, y, v, h = env.episode.ego
        box = np.array([x, y, h, *env.episode.ego_size])
        others = env.episode.others
        assert not overlaps(box, np.ascontiguousarray(others[:, [0, 1, 3, 4, 5]])).any(), f"seed {seed} starts in a collision"
        while True:
            obs, reward, terminated, truncated, info = env.step(4)
            errors, missing = env.traffic.recorded.position_errors(env.episode.frame)
            assert missing == 0
            if errors.size:
                worst_error = max(worst_error, float(errors.max()))
            if terminated or truncated:
                break
        assert terminated != truncated
        reason = info["end"] if info["end"] else ("completed" if info["completed"] else None)
        assert reason is not None, f"seed {seed} ended without a reason"
        if truncated:
            assert reason == "time limit"
        reasons.add(reason.split(":")[0])
    env.close()
    assert worst_error <= 0.3
    assert "time limit" in reasons or "completed" in reasons


def test_reward_terms_add_up_and_progress_is_monotone(interaction_dir):
    env = CoordinatorEnv(sr_config(interaction_dir, duration=20.0))
    trace = run_episode(env, seed=5, action=6)
    env.close()
    progress = [info["progress"] for _, _, info in trace]
    assert all(b >= a for a, b in zip(progress, progress[1:]))
    for _, reward, info in trace[1:]:
        assert reward == pytest.approx(sum(info["rewards"].values()))
        assert set(info["rewards"]) == {"progress", "completion", "collision", "failure", "offroad", "switch",
                                        "time"}
        assert info["rewards"]["switch"] == info["rewards"]["time"] == 0.0  # the paper's reward prices neither
        assert len(info["substeps"]["t"]) <= 10
    assert sum(info["rewards"]["progress"] for _, _, info in trace[1:]) == pytest.approx(10.0 * progress[-1])


def _colour_centroid(img: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    mask = np.all(np.abs(img.astype(int) - np.array(colour)) <= 8, axis=2)
    rows, cols = np.nonzero(mask)
    assert rows.size > 0, f"no pixel of colour {colour}"
    return np.array([cols.mean(), rows.mean()])


def test_rgb_array_shows_the_ego_and_recorded_vehicles_where_their_poses_say(interaction_dir):
    env = CoordinatorEnv(sr_config(interaction_dir, duration=5.0), render_mode="rgb_array")
    env.reset(seed=2)
    env.step(5)
    img = env.render()
    h, w, _ = img.shape
    assert (h, w) == (600, 600)
    scaling = env.config["scaling"]
    surface = env.viewer.sim_surface
    def to_pixel(xy):  # world -> north-up image pixel
        col = (xy[0] - surface.origin[0]) * scaling
        row = h - 1 - (xy[1] - surface.origin[1]) * scaling
        return np.array([col, row])
    ego_px = _colour_centroid(img, (50, 200, 0))
    assert np.linalg.norm(ego_px - to_pixel(env.episode.ego[:2])) < 3.0
    # A recorded vehicle in view, drawn alone in its colour near its pose.
    visible = [o for o in env.episode.others if np.all((to_pixel(o[:2]) > 20) & (to_pixel(o[:2]) < 580))]
    assert visible, "no recorded vehicle in view"
    px = to_pixel(visible[0][:2]).astype(int)
    patch = img[px[1] - 4: px[1] + 5, px[0] - 4: px[0] + 5].astype(int)
    assert np.any(np.all(np.abs(patch - np.array([100, 200, 255])) <= 8, axis=2))
    env.close()


def test_bad_config_names_the_key(interaction_dir):
    with pytest.raises(ConfigError, match="unknown key 'speeed'"):
        CoordinatorEnv(sr_config(interaction_dir, speeed=3))
    with pytest.raises(ConfigError, match="config.agents: expected one of replay, reactive, got 'ghosts'"):
        CoordinatorEnv(sr_config(interaction_dir, agents="ghosts"))
    with pytest.raises(ConfigError, match="config.reward: unknown key 'bonus'"):
        CoordinatorEnv(sr_config(interaction_dir, reward={"bonus": 1.0}))
    with pytest.raises(ScenarioError, match="unknown scenario 'Nowhere'"):
        CoordinatorEnv({"scenario": "Nowhere", "dataset_dir": str(interaction_dir)})
    with pytest.raises(SpecError, match="no_such_bank"):
        CoordinatorEnv(sr_config(interaction_dir, controllers="no_such_bank"))


@pytest.mark.parametrize(("env_id", "scenario"), [("hctrl/Intersection-v0", "intersection"),
                                                   ("hctrl/Roundabout-v0", "roundabout")])
def test_bundled_ids_keep_their_scenario_whatever_the_config(env_id, scenario):
    bundled(scenario)
    env = gym.make(env_id, config={"duration": 5.0})
    assert env.unwrapped.config["scenario"] == scenario
    assert env.unwrapped.episode.recording.parent.name == scenario
    env.close()


def test_planners_see_each_cars_yaw_rate_from_its_recorded_headings(tmp_path):
    from hctrl_sumo.envs.traffic import YAW_SMOOTHING
    from hctrl_sumo.sim.replay import VEHICLE_PREFIX
    from hctrl_sumo.paths import CONTROLLERS_DIR

    spec = (CONTROLLERS_DIR / "cilqr9.toml").read_text(encoding="utf-8")
    assert 'predictor = "constant_velocity"' in spec
    bank = tmp_path / "turning.toml"
    bank.write_text(spec.replace('predictor = "constant_velocity"', 'predictor = "constant_turn"'), encoding="utf-8")
    default = gym.make("hctrl/Roundabout-v0", config={"reactive_followers": False})
    try:  # the default predictor reads no yaw rates, so none are estimated
        default.reset(seed=3)
        default.step(8)
        assert not default.unwrapped.episode.others_yaw_rate.any()
    finally:
        default.close()
    env = gym.make("hctrl/Roundabout-v0", config={"reactive_followers": False, "controllers": str(bank)})
    try:
        env.reset(seed=3)
        for _ in range(2):
            env.step(8)
        u = env.unwrapped
        tracks, dt = u.traffic.tracks, 0.1
        scene = u.driver.scene(u.episode)
        assert scene.yaw_rates is not None and len(scene.yaw_rates) == len(scene.obstacles)
        checked = turning = 0
        for vid, rate in zip(u.episode.others_ids, u.episode.others_yaw_rate):
            rows = tracks.track_rows(int(vid[len(VEHICLE_PREFIX):]))
            frames = tracks.frame_id[rows]
            if frames[0] > u.episode.start_frame:
                continue  # appeared during the episode: its estimate starts later
            psi = tracks.psi_rad[rows][(frames >= u.episode.start_frame) & (frames <= u.episode.frame)]
            expected = 0.0
            for a, b in zip(psi[:-1], psi[1:]):
                expected = YAW_SMOOTHING * expected + (1 - YAW_SMOOTHING) * math.remainder(b - a, math.tau) / dt
            assert rate == pytest.approx(expected, abs=1e-9), vid
            checked += 1
            turning += abs(rate) > 0.1
        assert checked >= 3 and turning >= 1  # a roundabout: some cars are on the ring or turning
    finally:
        env.close()


def test_a_recorded_car_entering_where_the_ego_is_is_not_replayed():
    from hctrl_sumo.envs.traffic import START_HEADWAY_S

    env = gym.make("hctrl/Roundabout-v0", config={"split": "test"})
    try:
        _, info = env.reset(seed=134)
        u = env.unwrapped
        start, ego_at, seen = u.episode.start_frame, {}, set()
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(8)
            done = terminated or truncated
            sub = info["substeps"]
            for k in range(len(sub["t"])):
                ego_at[start + int(round(sub["t"][k] * 10))] = (sub["x"][k], sub["y"][k], sub["v"][k], sub["psi"][k])
            seen.update(u.episode.others_ids)
        tracks = u.traffic.tracks
        assert u.traffic.entry_excluded, "episode 134 of the test split has a car entering onto the ego"
        length, width = u.episode.ego_size
        pad = 2.0 * u.config["start_clearance"]
        at_start = u.traffic.recorded.excluded - set(u.traffic.entry_excluded)  # removed at the start (start box)
        born_later = 0
        for tid in np.unique(tracks.track_id).tolist():
            rows = tracks.track_rows(tid)
            birth = int(tracks.frame_id[rows][0])
            if not (start < birth <= max(ego_at)) or tid in at_start:
                continue
            born_later += 1
            x, y, v, h = ego_at[birth]
            ahead = START_HEADWAY_S * v
            box = np.array([x + 0.5 * ahead * math.cos(h), y + 0.5 * ahead * math.sin(h), h,
                            length + pad + ahead, width + pad])
            r = rows.start
            car = np.array([[tracks.x[r], tracks.y[r], tracks.psi_rad[r], tracks.length[r], tracks.width[r]]])
            on_ego = bool(overlaps(box, car)[0])
            assert (tid in u.traffic.entry_excluded) == on_ego, tid
            assert (f"rec{tid}" in seen) != on_ego, tid  # the others all appear
        assert born_later > len(u.traffic.entry_excluded)
    finally:
        env.close()


def test_sr_test_episodes_start_after_every_training_episode_ends(interaction_dir):
    from hctrl_sumo.dataset.scenario import load_scenario
    from hctrl_sumo.dataset.tracks import load_tracks

    sc = load_scenario("DR_USA_Roundabout_SR", interaction_dir)
    tracks = load_tracks(sc.track_file(0))
    starts = {}
    for split in ("train", "test"):
        env = gym.make("hctrl/INTERACTION-v0", config=sr_config(interaction_dir, split=split))
        try:
            u = env.unwrapped
            starts[split] = []
            for seed in range(3):
                env.reset(seed=seed)
                starts[split].append(u.episode.start_frame)
            horizon = int(round(u.config["duration"] * u.config["simulation_frequency"]))
        finally:
            env.close()
    test_lo, _ = sc.start_window(tracks, horizon, "test")
    assert max(starts["train"]) + horizon <= test_lo <= min(starts["test"])


def test_observation_ends_with_the_driving_controller_the_route_frame_pose_and_the_elapsed_time():
    """The ego features come after the paper's observation (k nearest vehicles, speed, progress, goal), the default."""
    bundled("roundabout")
    env = gym.make("hctrl/Roundabout-v0", config={
        "split": "test", "observation": {"controller": True, "route_frame": True, "time": True}})
    paper = SubprocessEnv(functools.partial(make_env, "hctrl/Roundabout-v0", {"split": "test"}))  # one SUMO a process
    u = env.unwrapped
    n = len(u.bank)
    assert paper.observation_space.shape == (8 * 6 + 2 + 3,)
    assert env.observation_space.shape == (8 * 6 + 2 + 3 + n + 3 + 1,)
    seen_laterals = []
    for seed in (5, 6):
        obs, _ = env.reset(seed=seed)
        base, _ = paper.reset(seed=seed)
        assert np.array_equal(obs[:base.size], base)
        assert not obs[base.size:base.size + n].any()  # no controller chosen yet
        assert obs[-1] == 0.0
        for t, action in enumerate((8, 8, 2)):
            obs, _, terminated, truncated, info = env.step(action)
            base, *_ = paper.step(action)
            assert np.array_equal(obs[:base.size], base)
            onehot = obs[base.size:base.size + n]
            assert onehot.sum() == 1.0 and onehot[action] == 1.0
            ep = u.episode
            s, lateral = ep.route.project(ep.ego[:2], s_hint=ep.s)
            dh = ep.ego[3] - ep.route.point_at(ep.s)[2]
            np.testing.assert_allclose(obs[-4:-1], [lateral / u.config["offroad_distance"], math.cos(dh),
                                                    math.sin(dh)], atol=1e-5)
            assert obs[-1] == pytest.approx((t + 1) / u.config["duration"], abs=1e-6)
            seen_laterals.append(obs[-4])
            if terminated or truncated:
                break
    assert len(set(np.round(seen_laterals, 4))) > 1  # the offset moves with the ego
    env.close()
    paper.close()


def _priced_beside_paper(reward: dict, seed: int):
    """The bundled roundabout's test split with the ``reward`` prices, and beside it (in a process of its own:
    one SUMO a process) the same env with the paper's reward, both reset with ``seed``."""
    bundled("roundabout")
    env = gym.make("hctrl/Roundabout-v0", config={"split": "test", "reward": reward})
    paper = SubprocessEnv(functools.partial(make_env, "hctrl/Roundabout-v0", {"split": "test"}))
    env.reset(seed=seed)
    paper.reset(seed=seed)
    return env, paper


def test_switch_cost_is_paid_on_each_change_of_controller_and_changes_nothing_else():
    env, paper = _priced_beside_paper({"switch": -0.5}, seed=5)
    paid = []
    for action in (8, 8, 2, 2, 8):
        obs, reward, terminated, truncated, info = env.step(action)
        base_obs, base_reward, *_ = paper.step(action)
        assert np.array_equal(obs, base_obs)
        assert reward == pytest.approx(base_reward + info["rewards"]["switch"])
        assert reward == pytest.approx(sum(info["rewards"].values()))
        paid.append(info["rewards"]["switch"])
        assert not (terminated or truncated)
    assert paid == [0.0, 0.0, -0.5, 0.0, -0.5]  # the first choice is no switch
    env.reset(seed=5)
    assert env.step(2)[4]["rewards"]["switch"] == 0.0  # nor is the first choice after a reset
    env.close()
    paper.close()


def test_time_price_is_paid_per_second_driven_and_changes_nothing_else():
    env, paper = _priced_beside_paper({"time": -0.2}, seed=3)
    paid, driven = [], []
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(8)
        base_obs, base_reward, *_ = paper.step(8)
        assert np.array_equal(obs, base_obs)
        assert reward == pytest.approx(base_reward - 0.2 * len(info["substeps"]["t"]) * 0.1)
        assert reward == pytest.approx(sum(info["rewards"].values()))
        paid.append(info["rewards"]["time"])
        driven.append(len(info["substeps"]["t"]))
        if terminated or truncated:
            break
    assert terminated and driven[-1] < 10  # the last step ended part-way: only its seconds are priced
    assert sum(paid) == pytest.approx(-0.2 * info["substeps"]["t"][-1])  # the price of the episode's duration
    env.close()
    paper.close()


def test_partial_observation_table_keeps_the_other_keys_and_a_wrong_flag_is_named():
    bundled("roundabout")
    env = CoordinatorEnv({"scenario": "roundabout", "observation": {"vehicles_count": 4, "time": True}})
    assert env.config["observation"]["type"] == "Coordinator" and env.config["observation"]["vehicles_count"] == 4
    assert env.observation_space.shape == (4 * 6 + 2 + 3 + 1,)
    env.close()
    with pytest.raises(ConfigError, match="config.observation.time: expected true or false, got 'yes'"):
        CoordinatorEnv({"scenario": "roundabout", "observation": {"time": "yes"}})


@pytest.mark.parametrize(("main_file", "preloads_main"), [
    ("/home/me/run_folds.py", True),  # a script: its env registrations reach the simulator processes
    ("/venv/lib/python3.11/site-packages/ray/_private/workers/default_worker.py", False),  # a Ray actor's
])
def test_the_fork_server_imports_a_scripts_main_module_but_not_a_ray_workers(monkeypatch, main_file, preloads_main):
    main = type(sys)("__main__")
    main.__file__ = main_file
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert ("__main__" in forkserver_preload()) is preloads_main
    assert "hctrl_sumo.envs.bundled" in forkserver_preload()
