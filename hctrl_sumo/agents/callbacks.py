"""Training callbacks: stable-baselines3's CheckpointCallback and EvalCallback, with atomic files and seeded episodes.

Both keep SB3's file names and logger keys, so SB3's and rl-zoo3's tools read a run folder as theirs:
``rl_model_<N>_steps.zip`` and ``rl_model_replay_buffer_<N>_steps.pkl``; ``evaluations.npz`` (``timesteps``,
``results``, ``ep_lengths``, ``successes``), ``best_model.zip``, ``eval/mean_reward``, ``eval/mean_ep_length`` and
``eval/success_rate``. What they add: every file is written atomically (a kill leaves the previous one whole),
``latest.json`` names the last complete checkpoint pair, the periods count environment steps over all envs (SB3
counts calls, one per vectorised step), and evaluation episode i is ``reset(seed=eval_seed + i)`` every time, so
the curve compares like with like.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

from hctrl_sumo.agents.masking import MaskedDoubleDQN
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.fileio import atomic_open, atomic_write_json, atomic_write_text, make_folder

EVAL_COLUMNS = ("timesteps", "episodes", "failed", "mean_return", "std_return", "completion_rate", "collision_rate",
                "mean_length")
"""Columns of ``evaluations.csv``."""

CHECKPOINT_PREFIX = "rl_model"
"""SB3's default ``name_prefix`` of CheckpointCallback."""


def _next_multiple(n: int, every: int) -> int:
    return (n // every + 1) * every


def save_model(model: DQN, path: Path) -> None:
    """``model.save`` to ``path``, atomically."""
    with atomic_open(path, "wb") as fh:
        model.save(fh)


def save_checkpoint(model: DQN, folder: Path, name_prefix: str = CHECKPOINT_PREFIX) -> None:
    """Write ``<prefix>_<N>_steps.zip`` and ``<prefix>_replay_buffer_<N>_steps.pkl`` (SB3's names), then point
    ``latest.json`` at them, each atomically.

    A process killed at any moment leaves ``latest.json`` naming a complete pair; older pairs are removed after.
    """
    make_folder(folder)
    n = model.num_timesteps
    names = {"model": f"{name_prefix}_{n}_steps.zip", "replay_buffer": f"{name_prefix}_replay_buffer_{n}_steps.pkl"}
    save_model(model, folder / names["model"])
    with atomic_open(folder / names["replay_buffer"], "wb") as fh:
        model.save_replay_buffer(fh)
    atomic_write_json(folder / "latest.json", {"num_timesteps": n, **names})
    keep = {*names.values(), "latest.json"}
    for item in folder.iterdir():
        if item.name not in keep and not item.name.startswith("."):
            item.unlink()


def latest_checkpoint(folder: Path) -> dict[str, Any] | None:
    """The ``latest.json`` record of a checkpoint folder (``num_timesteps``, ``model``, ``replay_buffer`` file
    names, whichever naming wrote them), or ``None`` when there is none."""
    path = folder / "latest.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text())


class AtomicCheckpointCallback(CheckpointCallback):
    """SB3's CheckpointCallback (model and replay buffer), saved atomically with ``latest.json``.

    It saves at the start of a rollout, where the last step's transition is in the buffer and its gradient
    update is done, so a resumed run continues exactly.

    :param save_freq: environment steps (over all envs) between checkpoints.
    :param save_path: the checkpoint folder.
    """

    def __init__(self, save_freq: int, save_path: Path) -> None:
        super().__init__(save_freq, str(save_path), name_prefix=CHECKPOINT_PREFIX, save_replay_buffer=True)
        self._next = save_freq

    def _on_training_start(self) -> None:
        self._next = _next_multiple(self.num_timesteps, self.save_freq)

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next:
            save_checkpoint(self.model, Path(self.save_path), self.name_prefix)
            self._next = _next_multiple(self.num_timesteps, self.save_freq)

    def _on_step(self) -> bool:
        return True


def greedy_episode(model: DQN, env: gym.Env, seed: int) -> tuple[float, int, dict[str, Any]]:
    """One greedy episode ``env.reset(seed=seed)``: its return, its length (steps) and its last info."""
    obs, info = env.reset(seed=seed)
    total, length, done = 0.0, 0, False
    while not done:
        if isinstance(model, MaskedDoubleDQN):  # a masked run is evaluated as it trained
            action = int(model.masked_greedy(obs, info["action_mask"])[0])
        else:
            action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        length += 1
        done = terminated or truncated
    return total, length, info


def _stats(returns: list[float], lengths: list[int], completed: int, crashed: int, failed: int) -> dict[str, Any]:
    n = len(returns)
    nan = float("nan")
    return {"episodes": n + failed, "failed": failed, "mean_return": float(np.mean(returns)) if n else nan,
            "std_return": float(np.std(returns)) if n else nan, "completion_rate": completed / n if n else nan,
            "collision_rate": crashed / n if n else nan, "mean_length": float(np.mean(lengths)) if n else nan}


def read_evaluations_csv(path: Path, up_to: int | None = None) -> list[dict[str, str]]:
    """The rows of ``evaluations.csv`` (as text), those up to step ``up_to`` when given; none without a file."""
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [row for row in csv.DictReader(fh) if up_to is None or int(row["timesteps"]) <= up_to]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=EVAL_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


class SeededEvalCallback(EvalCallback):
    """SB3's EvalCallback on the same seeded greedy episodes at every evaluation, in a run folder.

    Writes ``evaluations.npz`` (SB3's arrays; a failed episode is NaN in ``results``, 0 in ``ep_lengths`` and
    false in ``successes``),
    ``evaluations.csv`` (:data:`EVAL_COLUMNS`) and, at each new best mean reward, ``best_model.zip``, all in
    ``log_dir`` and atomically. Logs SB3's keys and ``eval/completion_rate``, ``eval/collision_rate``.
    Completion and collision come from the last step's ``info["completed"]`` / ``info["crashed"]``, success
    from ``info["is_success"]`` (left out where the env has no such key). An episode whose simulator fails is
    counted in ``failed`` and left out of the means; the env is rebuilt with ``env_fn``. Resuming at step
    ``start`` keeps the evaluations made up to it, and their best.

    :param env_fn: builds the evaluation env (e.g. in its own process: libsumo runs one simulation per process).
    :param n_eval_episodes: episodes per evaluation.
    :param eval_freq: environment steps (over all envs) between evaluations.
    :param eval_seed: episode i is reset with ``eval_seed + i``.
    :param log_dir: the run folder.
    :param start: the step the run starts (or resumes) from.
    :param callback_on_new_best: SB3's: triggered at each new best mean reward.
    :param callback_after_eval: SB3's: triggered after every evaluation.
    :param after: called with each evaluation's CSV row once it is written (e.g. to report it to Ray Tune).
    """

    def __init__(self, env_fn: Callable[[], gym.Env], n_eval_episodes: int, eval_freq: int, eval_seed: int,
                 log_dir: Path, start: int = 0, callback_on_new_best: BaseCallback | None = None,
                 callback_after_eval: BaseCallback | None = None,
                 after: Callable[[Mapping[str, Any]], None] | None = None) -> None:
        self.env_fn, self.eval_seed, self.log_dir, self.after = env_fn, eval_seed, Path(log_dir), after
        self.env: gym.Env | None = env_fn()
        super().__init__(self.env, callback_on_new_best=callback_on_new_best,
                         callback_after_eval=callback_after_eval, n_eval_episodes=n_eval_episodes,
                         eval_freq=eval_freq, log_path=str(self.log_dir),
                         best_model_save_path=str(self.log_dir), deterministic=True, verbose=0, warn=False)
        self.rows: list[dict[str, Any]] = read_evaluations_csv(self.log_dir / "evaluations.csv", start)
        self._restore(start)
        self._next = eval_freq

    def _restore(self, start: int) -> None:
        path = self.log_dir / "evaluations.npz"
        if not path.is_file():
            return
        with np.load(path) as data:
            keep = data["timesteps"] <= start
            self.evaluations_timesteps = [int(t) for t in data["timesteps"][keep]]
            self.evaluations_results = [list(map(float, r)) for r in data["results"][keep]]
            self.evaluations_length = [list(map(int, n)) for n in data["ep_lengths"][keep]]
            if "successes" in data:
                self.evaluations_successes = [list(map(bool, s)) for s in data["successes"][keep]]
        means = [float(np.nanmean(r)) for r in self.evaluations_results if not np.isnan(r).all()]
        self.best_mean_reward = max(means, default=-np.inf)

    def _init_callback(self) -> None:
        # SB3's warns when the training env is not a DummyVecEnv; ours are SubprocVecEnv by design
        make_folder(self.log_dir)
        if self.callback_on_new_best is not None:
            self.callback_on_new_best.init_callback(self.model)

    def _on_training_start(self) -> None:
        self._next = _next_multiple(self.num_timesteps, self.eval_freq)

    @property
    def last_timesteps(self) -> int | None:
        """The step of the last evaluation, or ``None`` before the first."""
        return int(self.rows[-1]["timesteps"]) if self.rows else None

    def _episodes(self) -> tuple[list[float], list[int], list[bool | None], dict[str, Any]]:
        """Run the seeded episodes: returns (NaN where failed), lengths (0 where failed), successes (``None``
        where failed or not reported) and the CSV row."""
        returns, lengths, successes, completed, crashed, failed = [], [], [], 0, 0, 0
        for i in range(self.n_eval_episodes):
            try:
                if self.env is None:
                    self.env = self.env_fn()
                total, length, info = greedy_episode(self.model, self.env, self.eval_seed + i)
            except SimulationError:
                failed += 1
                returns.append(float("nan"))
                lengths.append(0)
                successes.append(None)
                if self.env is not None:
                    self.env.close()
                self.env = None
                continue
            returns.append(total)
            lengths.append(length)
            successes.append(None if info.get("is_success") is None else bool(info["is_success"]))
            completed += bool(info.get("completed", False))
            crashed += bool(info.get("crashed", False))
        ok = [i for i, n in enumerate(lengths) if n > 0]
        stats = _stats([returns[i] for i in ok], [lengths[i] for i in ok], completed, crashed, failed)
        return returns, lengths, successes, {"timesteps": self.num_timesteps, **stats}

    def evaluate_now(self) -> bool:
        """Evaluate at the current step, write the files, log; returns whether training goes on."""
        returns, lengths, successes, row = self._episodes()
        reported = [s for s in successes if s is not None]
        self.evaluations_timesteps.append(self.num_timesteps)
        self.evaluations_results.append(returns)
        self.evaluations_length.append(lengths)
        arrays: dict[str, Any] = {"timesteps": self.evaluations_timesteps, "results": self.evaluations_results,
                                  "ep_lengths": self.evaluations_length}
        if reported:
            self.evaluations_successes.append([bool(s) for s in successes])
            arrays["successes"] = self.evaluations_successes
        with atomic_open(self.log_dir / "evaluations.npz", "wb") as fh:
            np.savez(fh, **arrays)
        self.rows.append(row)
        _write_csv(self.log_dir / "evaluations.csv", self.rows)
        if self.after is not None:
            self.after(row)
        mean_reward = row["mean_return"]
        self.last_mean_reward = mean_reward
        self.logger.record("eval/mean_reward", mean_reward)
        self.logger.record("eval/mean_ep_length", row["mean_length"])
        if reported:
            self.logger.record("eval/success_rate", float(np.mean(reported)))
        for key in ("completion_rate", "collision_rate"):
            self.logger.record(f"eval/{key}", row[key])
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        go_on = True
        if mean_reward > self.best_mean_reward:
            self.best_mean_reward = mean_reward
            save_model(self.model, self.log_dir / "best_model.zip")
            if self.callback_on_new_best is not None:
                go_on = self.callback_on_new_best.on_step()
        if self.callback is not None:
            go_on = go_on and self._on_event()
        return go_on

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next = _next_multiple(self.num_timesteps, self.eval_freq)
        return self.evaluate_now()

    def close(self) -> None:
        """Close the evaluation env."""
        if self.env is not None:
            self.env.close()
            self.env = None
