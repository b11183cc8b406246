"""Masked Double DQN: the buffer's samples are SB3's with the next states' masks, the target's argmax and the
exploration stay among the allowed controllers, and a masked run is refused where it cannot be one."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import NStepReplayBuffer

from hctrl_sumo.agents.callbacks import greedy_episode
from hctrl_sumo.agents.masking import MaskedDoubleDQN, MaskedReplayBuffer, masked_kwargs
from hctrl_sumo.agents.runspec import load_run_spec
from hctrl_sumo.errors import SpecError

N_STATES, N_ACTIONS, GAMMA = 4, 3, 0.9
# state s allows every action but ALLOWED_OUT[s] (none where -1)
ALLOWED_OUT = (-1, 1, 2, 1)


def one_hot(s: int) -> np.ndarray:
    v = np.zeros(N_STATES, dtype=np.float32)
    v[s] = 1.0
    return v


def mask_of(s: int) -> np.ndarray:
    m = np.ones(N_ACTIONS, dtype=bool)
    if ALLOWED_OUT[s] >= 0:
        m[ALLOWED_OUT[s]] = False
    return m


class MaskedCycle(gym.Env):
    """States 0 -> 1 -> 2 -> 3 -> 0 ..., episodes of 6 steps; reward 1 for action 1; its masks as the coordinator
    env gives them (``action_masks()`` and ``info["action_mask"]``); it counts the actions it was given."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(N_STATES,), dtype=np.float32)
    action_space = gym.spaces.Discrete(N_ACTIONS)

    def __init__(self) -> None:
        self.chosen_out = 0
        self.chosen = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._s, self._t = 0, 0
        return one_hot(0), {"action_mask": mask_of(0)}

    def action_masks(self) -> np.ndarray:
        return mask_of(self._s)

    def step(self, action):
        self.chosen += 1
        self.chosen_out += int(not mask_of(self._s)[int(action)])
        self._s, self._t = (self._s + 1) % N_STATES, self._t + 1
        return one_hot(self._s), float(action == 1), False, self._t >= 6, {"action_mask": mask_of(self._s)}


def fill(buffer, transitions):
    for s, a, r, s2, done in transitions:
        buffer.add(one_hot(s)[None], one_hot(s2)[None], np.array([[a]]), np.array([r]), np.array([done]),
                   [{"action_mask": mask_of(s2)}])


TRANSITIONS = [(0, 0, 1.0, 1, False), (1, 1, -1.0, 2, False), (2, 2, 0.5, 3, False), (3, 0, 2.0, 0, True),
               (0, 2, 1.0, 1, False), (1, 1, 0.0, 2, False), (2, 0, 0.3, 3, False)]


@pytest.mark.parametrize("n_steps", [1, 3])
def test_masked_buffer_samples_are_sb3s_with_the_next_states_masks(n_steps):
    space_o, space_a = MaskedCycle.observation_space, MaskedCycle.action_space
    masked = MaskedReplayBuffer(50, space_o, space_a, device="cpu", n_steps=n_steps, gamma=GAMMA)
    plain = NStepReplayBuffer(50, space_o, space_a, device="cpu", n_steps=n_steps, gamma=GAMMA)
    fill(masked, TRANSITIONS)
    fill(plain, TRANSITIONS)
    np.random.seed(7)
    a = masked.sample(32)
    np.random.seed(7)
    b = plain.sample(32)
    for name in ("observations", "actions", "next_observations", "dones", "rewards", "discounts"):
        assert th.equal(getattr(a, name), getattr(b, name)), name
    next_states = a.next_observations.argmax(dim=1).numpy()
    np.testing.assert_array_equal(a.next_action_masks.numpy(), np.stack([mask_of(s) for s in next_states]))


def test_masked_target_selects_the_best_allowed_next_controller():
    env = MaskedCycle()
    model = MaskedDoubleDQN("MlpPolicy", env, policy_kwargs={"net_arch": []}, learning_starts=0, gamma=GAMMA,
                            buffer_size=50, seed=0, device="cpu", **masked_kwargs(1, GAMMA))
    q_online = np.array([[0.0, 1.0, 2.0], [0.0, 9.0, 1.0], [0.0, 1.0, 9.0], [3.0, 9.0, 1.0]], dtype=np.float32)
    q_target = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [10.0, 11.0, 12.0]], dtype=np.float32)
    for net, table in ((model.q_net, q_online), (model.q_net_target, q_target)):
        with th.no_grad():
            net.q_net[0].weight.copy_(th.as_tensor(table.T))
            net.q_net[0].bias.zero_()
    fill(model.replay_buffer, [(0, 0, 0.0, s2, False) for s2 in range(N_STATES)])
    batch = model.replay_buffer.sample(16)
    chosen = model._next_q_online(batch).argmax(dim=1).numpy()
    # the online argmax is out in states 1, 2 and 3: the best allowed one is chosen (state 1: 2, 2: 1, 3: 0)
    expected = np.array([2, 2, 1, 0])[batch.next_observations.argmax(dim=1).numpy()]
    np.testing.assert_array_equal(chosen, expected)
    greedy = model.masked_greedy(np.eye(N_STATES, dtype=np.float32), np.stack([mask_of(s) for s in range(4)]))
    assert greedy.tolist() == [2, 2, 1, 0]


def test_masked_run_explores_and_acts_only_among_the_allowed_controllers():
    env = MaskedCycle()
    model = MaskedDoubleDQN("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, learning_starts=20, gamma=GAMMA,
                            buffer_size=200, seed=3, device="cpu", train_freq=2, **masked_kwargs(3, GAMMA))
    model.learn(120)
    inner = model.get_env().envs[0].unwrapped
    assert inner.chosen == 120 and inner.chosen_out == 0
    # the actions stored are those taken: none of them masked at its state
    states = model.replay_buffer.observations[:120, 0].argmax(axis=1)
    actions = model.replay_buffer.actions[:120, 0, 0].astype(int)
    assert all(mask_of(s)[a] for s, a in zip(states, actions))
    # the evaluations during a masked run choose among the allowed controllers too
    env = MaskedCycle()
    _, length, _ = greedy_episode(model, env, seed=0)
    assert length == env.chosen == 6 and env.chosen_out == 0


@pytest.mark.parametrize("body", ['algo = "dqn"\naction_mask = "plan"', 'exploration_hold = 5\naction_mask = "plan"'])
def test_a_masked_run_needs_double_dqn_and_per_step_exploration(tmp_path, body):
    p = tmp_path / "s.toml"
    p.write_text(f"[run]\n{body}\n")
    with pytest.raises(SpecError, match="action_mask needs algo"):
        load_run_spec(p)
