"""Double DQN (van Hasselt, Guez, Silver 2015) as a stable-baselines3 ``DQN`` that overrides ``train()`` only.

Vanilla DQN bootstraps from ``max_a Q_target(s', a)``, which both selects and evaluates the next action with the
same (noisy) network and so over-estimates. Double DQN selects the next action with the online network and
evaluates it with the target network: ``Q_target(s', argmax_a Q_online(s', a))``. Everything else (n-step
discounts, Huber loss, gradient clipping, logger keys, saving and loading) is SB3's.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import DQN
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
    """stable-baselines3 ``DQN`` with the Double-DQN target; constructor, ``learn``, ``save`` and ``load`` unchanged."""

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
                    self.q_net(replay_data.next_observations),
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
