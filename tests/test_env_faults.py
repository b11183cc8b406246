"""SUMO failing under the real environment: a clear error from the env, a failed episode in an evaluation."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest

import hctrl_sumo.envs  # noqa: F401
from hctrl_sumo.agents.policies import FixedPolicy
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.eval.evaluate import evaluate


class SumoDiesAt(gym.Wrapper):
    """Closes SUMO under the env at coordinator step ``step`` of the episode reset with ``seed``."""

    def __init__(self, env: gym.Env, seed: int, step: int) -> None:
        super().__init__(env)
        self.kill_seed, self.kill_step, self.seed_now, self.count = seed, step, None, 0

    def reset(self, *, seed=None, options=None):
        self.seed_now, self.count = seed, 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.count += 1
        if self.seed_now == self.kill_seed and self.count == self.kill_step:
            self.env.unwrapped.traffic.world.session.api.close()
        return self.env.step(action)


def test_sumo_dying_mid_episode_is_a_clear_simulation_error():
    env = SumoDiesAt(gym.make("hctrl/Roundabout-v0", config={"duration": 10.0}), seed=4, step=2)
    env.reset(seed=4)
    env.step(5)
    with pytest.raises(SimulationError, match=r"SUMO failed at frame \d+ of vehicle_tracks_\d+\.csv \(scenario roundabout\)"):
        env.step(5)
    env.reset(seed=5)  # the env recovers: a new episode starts a new SUMO
    _, _, terminated, truncated, info = env.step(5)
    assert info["frame"] > info["start_frame"]
    env.close()


def test_evaluation_records_the_failed_episode_and_goes_on(tmp_path):
    def make_env(overrides):
        return SumoDiesAt(gym.make("hctrl/Roundabout-v0", config={"duration": 6.0, "split": "test", **overrides}),
                          seed=11, step=2)

    results = evaluate(make_env, {"cilqr:6": FixedPolicy(5)}, episodes=3, seed=10, out_dir=tmp_path, progress=False)
    row = results["cilqr:6"]
    assert row["failed"] == 1
    assert row["episodes"] == 3
    journal = next((tmp_path / "episodes").glob("*.jsonl")).read_text().splitlines()[1:]
    episodes = [json.loads(line) for line in journal]
    failed = [e for e in episodes if e["failed"]]
    assert [e["seed"] for e in failed] == [11]
    assert "SUMO failed" in failed[0]["reason"]
    assert all(not e["failed"] for e in episodes if e["seed"] != 11)
