"""Held (ez-greedy) exploration: exploring steps repeat their random controller, a hold ends with its episode,
greedy steps are the network's argmax, and a model trained this way saves and loads as a plain DoubleDQN."""

from __future__ import annotations

import zipfile

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from hctrl_sumo.agents.ddqn import DoubleDQN
from hctrl_sumo.agents.exploration import HeldExploration, hold_duration, with_held_exploration

N_ACTIONS = 9


class ActionLog(gym.Env):
    """Episodes of ``length`` steps; every action taken and the observation it was taken at are logged."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = gym.spaces.Discrete(N_ACTIONS)

    def __init__(self, length: int) -> None:
        self.length = length
        self.log: list[tuple[int, int, np.ndarray]] = []  # (episode, action, observation)
        self.episode = -1

    def _obs(self) -> np.ndarray:
        return self.np_random.uniform(-1.0, 1.0, size=3).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        self.obs = self._obs()
        return self.obs, {}

    def step(self, action):
        self.log.append((self.episode, int(action), self.obs))
        self.t += 1
        self.obs = self._obs()
        return self.obs, 0.0, self.t >= self.length, False, {}


def repeat_fraction(log) -> float:
    """Share of steps (after an episode's first) taking the same action as the step before."""
    same = [a == b for (e0, a, _), (e1, b, _) in zip(log, log[1:]) if e0 == e1]
    return float(np.mean(same))


def exploring_run(hold: int, length: int, steps: int = 3000) -> ActionLog:
    env = ActionLog(length)
    cls = with_held_exploration(DoubleDQN, hold)
    # learning_starts beyond the run: every step explores (epsilon is 1 before the first update)
    cls("MlpPolicy", env, learning_starts=10 * steps, seed=3, device="cpu",
        policy_kwargs={"net_arch": [8]}).learn(steps)
    return env


def test_hold_one_is_sb3s_own_class():
    assert with_held_exploration(DoubleDQN, 1) is DoubleDQN
    held = with_held_exploration(DoubleDQN, 4)
    assert issubclass(held, DoubleDQN) and issubclass(held, HeldExploration) and held.exploration_hold == 4


def test_hold_lengths_are_capped_zeta_two():
    np.random.seed(0)
    n = np.array([hold_duration(10) for _ in range(20000)])
    assert n.min() == 1 and n.max() == 10
    # zeta(2): P(1) = 6 / pi^2 = 0.608, P(2) = P(1) / 4; the cap collects the tail P(n >= 10) = 0.064
    assert np.mean(n == 1) == pytest.approx(6 / np.pi ** 2, abs=0.015)
    assert np.mean(n == 2) == pytest.approx(1.5 / np.pi ** 2, abs=0.01)
    assert np.mean(n == 10) == pytest.approx(0.064, abs=0.01)


def test_exploring_steps_hold_their_controller():
    plain = repeat_fraction(exploring_run(1, length=50).log)
    held = repeat_fraction(exploring_run(10, length=50).log)
    # uniform draws every step repeat 1/9 of the time; zeta(2) holds capped at 10 (mean 2.36 steps) about 0.62
    assert plain == pytest.approx(1 / N_ACTIONS, abs=0.04)
    assert held == pytest.approx(1 - (1 / 2.36) * (1 - 1 / N_ACTIONS), abs=0.06)


def test_a_held_controller_ends_with_its_episode():
    # two-step episodes: a hold carried over into the next episode would repeat across the boundary; within an
    # episode the second step repeats the first as often as with longer episodes
    env = exploring_run(10, length=2)
    firsts = [a for (e, a, _), (e_prev, _, _) in zip(env.log[1:], env.log) if e != e_prev]
    lasts = [a for (e, a, _), (e_next, _, _) in zip(env.log, env.log[1:]) if e != e_next]
    across = float(np.mean(np.array(firsts) == np.array(lasts)))
    assert across == pytest.approx(1 / N_ACTIONS, abs=0.04)
    assert repeat_fraction(env.log) > 0.4


def test_greedy_steps_are_the_networks_argmax_in_a_vector_env():
    envs = [ActionLog(7), ActionLog(7)]
    venv = DummyVecEnv([lambda e=e: e for e in envs])
    cls = with_held_exploration(DoubleDQN, 10)
    model = cls("MlpPolicy", venv, learning_starts=0, gradient_steps=0, exploration_initial_eps=0.0,
                exploration_final_eps=0.0, seed=5, device="cpu", policy_kwargs={"net_arch": [16]})
    model.learn(100)
    for env in envs:
        obs = np.stack([o for _, _, o in env.log])
        expected, _ = model.policy.predict(obs, deterministic=True)
        assert [a for _, a, _ in env.log] == expected.tolist()
        assert len(set(expected.tolist())) > 1  # the check would be empty on a network with one argmax


def test_a_held_exploration_model_loads_as_a_double_dqn(tmp_path):
    env = ActionLog(5)
    model = with_held_exploration(DoubleDQN, 6)("MlpPolicy", env, learning_starts=10, seed=1, device="cpu",
                                                policy_kwargs={"net_arch": [8]})
    model.learn(40)
    model.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as z:
        assert b"_hold_left" not in z.read("data")
    loaded = DoubleDQN.load(tmp_path / "m.zip", device="cpu")
    obs = np.stack([o for _, _, o in env.log])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])
