"""Double DQN (van Hasselt, Guez, Silver 2015) as a stable-baselines3 ``DQN`` that overrides ``train()`` only.

Vanilla DQN bootstraps from ``max_a Q_target(s', a)``, which both selects and evaluates the next action with the
same (noisy) network and so over-estimates. Double DQN selects the next action with the online network and
evaluates it with the target network: ``Q_target(s', argmax_a Q_online(s', a))``. Everything else (n-step
discounts, Huber loss, gradient clipping, logger keys, saving and loading) is SB3's.

:class:`DuelingDQNPolicy` (Wang et al. 2016) is the same MLP with its output layer split in two: a state value
``V(s)`` and advantages ``A(s, a)``, recombined as ``Q = V + A - mean_a A``. It is for tasks where many actions
have nearly the same value (most seconds, every controller of the bank drives about as well), where a plain
Q-network's argmax is decided by its approximation error.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn
from torch.nn import functional as F


def double_dqn_targets(
    q_online_next: th.Tensor,
    q_target_next: th.Tensor,
    rewards: th.Tensor,
    dones: th.Tensor,
    discounts: th.Tensor | float,
) -> th.Tensor:
    """The Double-DQN TD target ``r + (1 - done) * discount * Q_target(s', argmax_a Q_online(s', a))``.

    :param q_online_next: online network's Q-values at the next observations, shape (batch, n_actions).
    :param q_target_next: target network's Q-values at the next observations, shape (batch, n_actions).
    :param rewards: shape (batch, 1).
    :param dones: 1.0 where the episode terminated, shape (batch, 1).
    :param discounts: gamma, or gamma**n per sample for n-step returns, shape (batch, 1).
    :return: targets, shape (batch, 1).
    """
    next_actions = q_online_next.argmax(dim=1, keepdim=True)
    next_values = th.gather(q_target_next, dim=1, index=next_actions)
    return rewards + (1 - dones) * discounts * next_values


class DoubleDQN(DQN):
    """stable-baselines3 ``DQN`` with the Double-DQN target; constructor, ``learn`` and ``save`` unchanged."""

    @classmethod
    def load(cls, *args, **kwargs):  # type: ignore[override]
        """SB3's ``load``, without its warning that a saved n-step run's ``n_steps`` is ignored: the saved
        ``NStepReplayBuffer`` and its ``replay_buffer_kwargs`` (n_steps, gamma) are SB3's own set-up, restored."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom "
                                                      r"`replay_buffer_class` \(`NStepReplayBuffer`\)")
            return super().load(*args, **kwargs)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """Do ``gradient_steps`` updates on minibatches of ``batch_size`` from the replay buffer."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # n-step replay stores gamma**n per sample (shorter where the episode ended early)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad():
                target_q_values = double_dqn_targets(
                    self._next_q_online(replay_data),
                    self.q_net_target(replay_data.next_observations),
                    replay_data.rewards,
                    replay_data.dones,
                    discounts,
                )

            current_q_values = self.q_net(replay_data.observations)
            current_q_values = th.gather(current_q_values, dim=1, index=replay_data.actions.long())

            loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    def _next_q_online(self, replay_data: Any) -> th.Tensor:
        """The online network's Q-values at the next observations, over which the next action is selected."""
        return self.q_net(replay_data.next_observations)


class DuelingHead(nn.Module):
    """The hidden layers, then a value and an advantage output: ``Q = V + A - mean_a A``.

    :param features_dim: input size.
    :param n_actions: number of actions.
    :param net_arch: units of the hidden layers.
    :param activation_fn: activation after each hidden layer.
    """

    def __init__(self, features_dim: int, n_actions: int, net_arch: list[int],
                 activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.body = nn.Sequential(*create_mlp(features_dim, 0, net_arch, activation_fn))
        last = net_arch[-1] if net_arch else features_dim
        self.value = nn.Linear(last, 1)
        self.advantage = nn.Linear(last, n_actions)

    def forward(self, features: th.Tensor) -> th.Tensor:
        h = self.body(features)
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


class DuelingQNetwork(QNetwork):
    """SB3's ``QNetwork`` with :class:`DuelingHead` as its ``q_net``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.q_net = DuelingHead(self.features_dim, int(self.action_space.n), list(self.net_arch), self.activation_fn)


class DuelingDQNPolicy(DQNPolicy):
    """SB3's ``DQNPolicy`` (online and target networks, optimizer, saving) with dueling Q-networks."""

    def make_q_net(self) -> DuelingQNetwork:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return DuelingQNetwork(**net_args).to(self.device)
