"""Masked Double DQN: the coordinator learns only among the controllers the env's action mask leaves.

The env's ``[action] mask`` (``env.action_masks()``, ``info["action_mask"]``; ``envs/plans.py``) rules out the
controllers whose plan from the current state fails, or, as planned, closes its gap to an obstacle or leaves the
road. A coordinator that is masked only when it is evaluated (``hctrl+plan:MODEL``) was trained on values that
assume it may choose those controllers: its Q-values of the allowed ones bootstrap from choices it will never
make. Trained masked, as invalid-action masking does it (Huang, Ontanon, "A Closer Look at Invalid Action
Masking in Policy Gradient Algorithms", 2022, for the discrete-action case):

- exploration draws its random controller among the allowed ones, and the greedy choice is the argmax over them;
- the Double-DQN target selects the next controller by the online network's argmax over the controllers allowed
  at the next state (the target network then evaluates that one): :class:`MaskedReplayBuffer` keeps each
  transition's next-state mask beside its next observation, n-step returns included.

Where the mask rules nothing out, every step is the unmasked algorithm's.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from hctrl_sumo.agents.ddqn import DoubleDQN


class MaskedSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` and the mask of the controllers allowed at each next observation."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor
    next_action_masks: th.Tensor


class MaskedReplayBuffer(NStepReplayBuffer):
    """SB3's ``NStepReplayBuffer`` (``n_steps = 1``: the plain one-step buffer) that also stores, for each
    transition, ``infos[i]["action_mask"]``: the mask at its next observation (the state the step reached)."""

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                 *args: Any, **kwargs: Any) -> None:
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)
        self.next_masks = np.ones((self.buffer_size, self.n_envs, int(action_space.n)), dtype=bool)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        pos = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        n = self.next_masks.shape[2]
        self.next_masks[pos] = [np.asarray(info.get("action_mask", np.ones(n, dtype=bool)), dtype=bool)
                                for info in infos]

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> MaskedSamples:
        """SB3's n-step sampling (same rewards, discounts, next observations and dones), with the next-state
        masks taken at the same index as the next observations."""
        env_indices = np.random.randint(0, self.n_envs, size=batch_inds.shape)
        # as SB3 does: the newest transition counts as truncated, so no n-step sum runs into the oldest one
        last_valid = self.pos - 1
        timeouts_kept = self.timeouts[last_valid].copy()
        self.timeouts[last_valid] = np.logical_or(timeouts_kept, np.logical_not(self.dones[last_valid]))
        indices = (batch_inds[:, None] + np.arange(self.n_steps)[None]) % self.buffer_size
        rewards = self._normalize_reward(self.rewards[indices, env_indices[:, None]], env)
        ended = np.logical_or(self.dones[indices, env_indices[:, None]], self.timeouts[indices, env_indices[:, None]])
        end = np.where(ended.any(axis=1), ended.argmax(axis=1), self.n_steps - 1)
        within = np.arange(self.n_steps)[None] <= end[:, None]
        target_discounts = self.gamma ** within.sum(axis=1, keepdims=True).astype(np.float32)
        returns = (rewards * self.gamma ** np.arange(self.n_steps, dtype=np.float32)[None] * within).sum(
            axis=1, keepdims=True)
        last = (batch_inds + end) % self.buffer_size
        next_obs = self._normalize_obs(self.next_observations[last, env_indices], env)
        dones = self.dones[last, env_indices][:, None].astype(np.float32)
        dones = dones * (1.0 - self.timeouts[last, env_indices][:, None].astype(np.float32))
        self.timeouts[last_valid] = timeouts_kept
        obs = self._normalize_obs(self.observations[batch_inds, env_indices], env)
        return MaskedSamples(
            observations=self.to_torch(obs), actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations=self.to_torch(next_obs), dones=self.to_torch(dones), rewards=self.to_torch(returns),
            discounts=self.to_torch(target_discounts),
            next_action_masks=th.as_tensor(self.next_masks[last, env_indices], device=self.device))


class MaskedDoubleDQN(DoubleDQN):
    """:class:`DoubleDQN` that explores, acts and bootstraps only among the controllers the env's action mask
    leaves (``env.action_masks()`` of each env of the vector env, ``info["action_mask"]`` in the buffer).

    Made with ``replay_buffer_class = MaskedReplayBuffer`` (:func:`masked_kwargs`); a loaded model is the same
    network, so ``hctrl+MODE:MODEL.zip`` evaluates it with its mask and ``hctrl:MODEL.zip`` without.
    """

    def _current_masks(self, n_envs: int) -> np.ndarray:
        assert self.env is not None, "a model needs its env to act in it"
        return np.asarray(self.env.env_method("action_masks"), dtype=bool).reshape(n_envs, -1)

    def _sample_action(self, learning_starts: int, action_noise: Any = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        masks = self._current_masks(n_envs)
        eps = 1.0 if self.num_timesteps < learning_starts else float(self.exploration_rate)
        assert self._last_obs is not None, "self._last_obs was not set"
        actions = self.masked_greedy(self._last_obs, masks)
        for i in range(n_envs):
            if np.random.rand() < eps:
                actions[i] = int(np.random.choice(np.flatnonzero(masks[i])))
        return actions, actions

    def masked_greedy(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """The argmax of the online network's Q-values among the allowed controllers, one per row of ``obs``.

        :param obs: observations, (n_envs, d) or (d,).
        :param masks: allowed controllers, (n_envs, n) or (n,).
        """
        tensor, _ = self.policy.obs_to_tensor(obs)
        with th.no_grad():
            q = self.policy.q_net(tensor).cpu().numpy()
        return np.where(np.asarray(masks, dtype=bool).reshape(q.shape), q, -np.inf).argmax(axis=1)

    def _next_q_online(self, replay_data: Any) -> th.Tensor:
        q = self.q_net(replay_data.next_observations)
        return q.masked_fill(~replay_data.next_action_masks, -th.inf)


def masked_kwargs(n_steps: int, gamma: float) -> dict[str, Any]:
    """The constructor keywords that give :class:`MaskedDoubleDQN` its masked buffer, n-step returns kept."""
    return {"replay_buffer_class": MaskedReplayBuffer, "n_steps": 1,
            "replay_buffer_kwargs": {"n_steps": n_steps, "gamma": gamma}}
