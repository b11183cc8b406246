"""Temporally-extended epsilon-greedy exploration for stable-baselines3's DQN (ez-greedy: Dabney, Ostrovski,
Barreto, "Temporally-Extended epsilon-Greedy Exploration", ICLR 2021).

SB3's epsilon-greedy draws a new uniform action at every step it explores. For the coordinator that is random
switching every second (the ``random`` baseline), so the replay buffer holds few stretches where one controller
drives through a whole conflict, which is what the best single controllers do. Here, when a step explores, the
random controller is held for ``n`` steps with ``n`` drawn from a zeta distribution (``P(n) ~ n^-2``, the
paper's choice) capped at ``exploration_hold``; while it is held, no new draw is made. ``epsilon`` follows SB3's
schedule unchanged (and is 1 before ``learning_starts``), and a held action ends with its episode.

``exploration_hold = 1`` is SB3's own epsilon-greedy, step for step: the mixin is then not used at all (see
:func:`with_held_exploration`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3 import DQN

ZETA_EXPONENT = 2.0  # the duration distribution P(n) ~ n^-2 of the ez-greedy paper


def hold_duration(cap: int) -> int:
    """A held action's length in steps: zeta(2) capped at ``cap``, from numpy's global generator (which SB3
    seeds with the run's seed)."""
    return int(min(np.random.zipf(ZETA_EXPONENT), cap))


class HeldExploration:
    """Mixin over SB3's ``DQN`` (or a subclass) replacing its per-step exploration with held random actions.

    Made by :func:`with_held_exploration`, which sets ``exploration_hold`` (an int > 1) on the subclass; the hold
    state is per environment of the vector env and is not saved (a resumed run starts with no action held).
    """

    exploration_hold: int = 1

    def _excluded_save_params(self) -> list[str]:  # type: ignore[misc]
        return [*super()._excluded_save_params(), "_hold_left", "_hold_action"]  # type: ignore[misc]

    def _hold_state(self, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
        left = getattr(self, "_hold_left", None)
        if left is None or len(left) != n_envs:
            self._hold_left = np.zeros(n_envs, dtype=np.int64)
            self._hold_action = np.zeros(n_envs, dtype=np.int64)
        return self._hold_left, self._hold_action

    def _sample_action(self, learning_starts: int, action_noise: Any = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        model: DQN = self  # type: ignore[assignment]
        left, held = self._hold_state(n_envs)
        eps = 1.0 if model.num_timesteps < learning_starts else float(model.exploration_rate)
        actions = np.empty(n_envs, dtype=np.int64)
        greedy_needed = np.zeros(n_envs, dtype=bool)
        for i in range(n_envs):
            if left[i] > 0:
                left[i] -= 1
            elif np.random.rand() < eps:
                held[i] = int(model.action_space.sample())
                left[i] = hold_duration(int(self.exploration_hold)) - 1
            else:
                greedy_needed[i] = True
                continue
            actions[i] = held[i]
        if greedy_needed.any():
            assert model._last_obs is not None, "self._last_obs was not set"
            greedy, _ = model.policy.predict(model._last_obs, deterministic=True)  # type: ignore[arg-type]
            greedy = np.asarray(greedy, dtype=np.int64).reshape(n_envs)
            actions[greedy_needed] = greedy[greedy_needed]
        return actions, actions

    def _store_transition(self, replay_buffer: Any, buffer_action: np.ndarray, new_obs: Any, reward: np.ndarray,
                          dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]
        left = getattr(self, "_hold_left", None)
        if left is not None:
            left[np.asarray(dones, dtype=bool)] = 0  # a held action ends with its episode


def with_held_exploration(cls: type[DQN], hold: int) -> type[DQN]:
    """``cls`` itself when ``hold <= 1``, else its subclass exploring with actions held up to ``hold`` steps."""
    if hold <= 1:
        return cls
    return type(f"Held{cls.__name__}", (HeldExploration, cls), {"exploration_hold": int(hold)})
