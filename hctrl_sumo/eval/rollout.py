"""Running an episode: a policy on an environment reset with a seed gives an :class:`EpisodeRecord`, which
evaluation (its metrics), figures and videos read. Nothing else in the package steps an environment.

A record holds every coordinator step's reward and ``info`` (the ego's state, progress, the chosen controller,
the 0.1 s sub-steps). On an environment of this process it also holds the trajectory's surroundings: the ego's
route and size, the controllers' names and reference speeds, the other vehicles at every step, and, when
rendered, a frame per step. On an environment in another process (evaluation's) it holds the steps only.
"""

from __future__ import annotations

import json
import math
import threading
from functools import cached_property
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.progress import Progress, TextColumn

from hctrl_sumo.agents.env_factory import controller_index, controller_v_refs, env_config_for, env_id_for, make_env
from hctrl_sumo.agents.policies import Policy, make_policy, split_policy_names
from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.eval.metrics import EpisodeMetrics, episode_metrics, failed_episode
from hctrl_sumo.maps.routes import TaskRoute

SUBSTEPS = ("t", "x", "y", "v", "psi", "accel", "steer", "ttc")


class Stopped(Exception):
    """An episode abandoned because the evaluation is stopping (another policy failed, or Ctrl-C)."""


@dataclass
class EpisodeRecord:
    """What one episode did, at every coordinator step and every 0.1 s sub-step.

    Coordinator-step arrays have ``K + 1`` rows: the state after reset, then after each of the ``K`` steps (read
    them once the episode has ended: they are computed once).

    :param policy: the policy's name as written on the command line. :param seed: the episode's reset seed.
    :param reset_info: the ``info`` of the reset. :param infos: the ``info`` of each step.
    :param rewards: the reward of each step.
    :param terminated, truncated: how the last step ended (``truncated``: the time limit).
    :param route: the ego's task route (None off this process). :param ego_size: ego length, width (m).
    :param v_refs: reference speed (m/s) of each controller of the bank.
    :param controller_names: bank names (``cilqr:3``), by action index.
    :param drives_itself: the environment's driver drove the ego (the ``sumo`` baseline), not the chosen controller.
    :param others: K + 1 arrays (M_k, 6) of the other vehicles: x, y, speed, heading, length, width.
    :param other_ids: K + 1 lists of their ids. :param frames: ``rgb_array`` frames (K + 1) when rendered.
    """

    policy: str
    seed: int
    reset_info: dict[str, Any]
    infos: list[dict[str, Any]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    terminated: bool = False
    truncated: bool = False
    route: TaskRoute | None = None
    ego_size: tuple[float, float] = (0.0, 0.0)
    v_refs: tuple[float, ...] = ()
    controller_names: tuple[str, ...] = ()
    drives_itself: bool = False
    others: list[np.ndarray] = field(default_factory=list)
    other_ids: list[list[str]] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def steps(self) -> int:
        """Number of coordinator steps."""
        return len(self.infos)

    @property
    def task(self) -> str:
        """``left``, ``right``, ``straight`` or ``uturn``."""
        return str(self.reset_info["task"])

    @cached_property
    def t(self) -> np.ndarray:
        """(K + 1,) time of each coordinator step's state (s from the episode's start)."""
        t = [0.0]
        for info in self.infos:
            # An episode can end part-way through a step (a collision), or before its first sub-step (a failure).
            step_t = info["substeps"]["t"]
            t.append(float(step_t[-1]) if len(step_t) else t[-1])
        return np.asarray(t)

    @cached_property
    def ego(self) -> np.ndarray:
        """(K + 1, 4) ego x, y [m], speed [m/s], heading [rad]."""
        return np.asarray([self.reset_info["ego"], *(i["ego"] for i in self.infos)], dtype=float)

    @cached_property
    def progress(self) -> np.ndarray:
        """(K + 1,) task progress, 0..1."""
        return np.asarray([0.0, *(float(i["progress"]) for i in self.infos)])

    @cached_property
    def controllers(self) -> np.ndarray:
        """(K,) the action index chosen at each step (-1 where the environment's driver drove the ego)."""
        return np.asarray([-1 if self.drives_itself else int(i["controller"]) for i in self.infos], dtype=int)

    @cached_property
    def substeps(self) -> dict[str, np.ndarray]:
        """``t, x, y, v, psi, accel, steer, ttc`` over every 0.1 s sub-step, the reset state first."""
        x, y, v, h = (float(a) for a in self.reset_info["ego"])
        first = {"t": 0.0, "x": x, "y": y, "v": v, "psi": h, "accel": 0.0, "steer": 0.0, "ttc": math.inf}
        return {k: np.concatenate([[first[k]], *(np.asarray(i["substeps"][k], dtype=float) for i in self.infos)])
                for k in SUBSTEPS}

    @property
    def end_reason(self) -> str | None:
        """Why it ended: ``None`` (completed), ``time limit``, ``collision``, ..."""
        return self.infos[-1]["end"] if self.infos else None

    @property
    def total_reward(self) -> float:
        """The episode's return."""
        return float(sum(self.rewards))

    @property
    def ended_early(self) -> bool:
        """Ended by a collision, a controller failure or leaving the road (not completed, not the time limit)."""
        return self.end_reason not in (None, "time limit")

    @property
    def outcome(self) -> str:
        """``completed``, ``time limit`` or the reason it ended early."""
        return "completed" if self.end_reason is None else self.end_reason

    def chosen_v_refs(self) -> np.ndarray:
        """(K,) reference speed (m/s) of the controller chosen at each step; NaN where the environment drove."""
        v = np.asarray(self.v_refs, dtype=float)
        return np.where(self.controllers >= 0, v[np.clip(self.controllers, 0, len(v) - 1)], np.nan)

    def arc_length(self) -> np.ndarray:
        """Arc length (m) along the route of every sub-step position, projected forward step by step."""
        assert self.route is not None, "the episode ran in another process: no route recorded"
        sub = self.substeps
        s_out = np.empty(len(sub["x"]))
        hint = None
        for i, (x, y) in enumerate(zip(sub["x"], sub["y"])):
            s_out[i], _ = self.route.project(np.array([x, y]), s_hint=hint)
            hint = s_out[i]
        return s_out

    def metrics(self, episode: int) -> EpisodeMetrics:
        """The episode's metrics, as episode ``episode`` of an evaluation."""
        return episode_metrics(episode, self.seed, self.rewards, self.infos,
                               truncated=bool(self.truncated and not self.terminated))


def _surroundings(env: gym.Env) -> tuple[list[str], np.ndarray] | None:
    episode = getattr(getattr(env, "unwrapped", None), "episode", None)
    return None if episode is None else (list(episode.others_ids), episode.others.copy())


def rollout(env: gym.Env, policy: Policy, seed: int, name: str = "", render: bool = False,
            on_step: Callable[[int], None] | None = None, stop: threading.Event | None = None) -> EpisodeRecord:
    """Run one episode of ``policy`` on ``env`` reset with ``seed`` and record it.

    :param env: a coordinator environment (in this process, or a :class:`~hctrl_sumo.agents.env_factory.SubprocessEnv`;
        ``render_mode="rgb_array"`` when ``render``).
    :param policy: a policy of :mod:`hctrl_sumo.agents.policies`. :param name: its name (kept in the record).
    :param seed: the reset seed. :param render: keep an ``rgb_array`` frame of the start and of every step.
    :param on_step: called with the step count after each coordinator step (progress display).
    :param stop: when set, the episode is abandoned before its next step (:class:`Stopped`).
    :raises SimulationError: the simulator failed.
    """
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    record = EpisodeRecord(policy=name, seed=seed, reset_info=info)
    local = _surroundings(env)
    if local is not None:
        u = env.unwrapped
        record.route, record.ego_size = u.episode.route, tuple(u.episode.ego_size)
        record.v_refs, record.controller_names = controller_v_refs(env), tuple(u.bank.names)
        record.drives_itself = not u.driver.chooses
        record.other_ids, record.others = [local[0]], [local[1]]
    if render:
        record.frames.append(env.render())
    done = False
    while not done:
        if stop is not None and stop.is_set():
            raise Stopped
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs, info))
        record.rewards.append(float(reward))
        record.infos.append(info)
        record.terminated, record.truncated = bool(terminated), bool(truncated)
        done = terminated or truncated
        if local is not None:
            ids, others = _surroundings(env)
            record.other_ids.append(ids)
            record.others.append(others)
        if render:
            record.frames.append(env.render())
        if on_step is not None:
            on_step(record.steps)
    return record


def run_episode(env: gym.Env, policy: Policy, episode: int, seed: int,
                stop: threading.Event | None = None) -> EpisodeMetrics:
    """The metrics of one episode of ``policy`` reset with ``seed``; a :class:`SimulationError` makes it a failed
    episode.

    :param episode: its index (recorded).
    :param stop: when set, the episode is abandoned before its next step (:class:`Stopped`).
    """
    steps = [0]
    try:
        record = rollout(env, policy, seed, on_step=lambda k: steps.__setitem__(0, k), stop=stop)
    except SimulationError as exc:
        return failed_episode(episode, seed, f"simulation error: {exc}", steps[0])
    return record.metrics(episode)


def env_key(policy: Policy) -> str:
    """What tells apart the environments policies need: episodes of policies with the same key can share one
    environment (``reset`` with the episode's seed makes every episode what it is on a fresh one)."""
    return env_key_of(policy.env_config)


def env_key_of(overrides: Mapping[str, Any]) -> str:
    """The key (:func:`env_key`) of the environment built with env config ``overrides``."""
    return json.dumps(dict(overrides), sort_keys=True)


def close_quietly(env: gym.Env) -> None:
    """Close ``env``, ignoring an error of its failed simulator."""
    try:
        env.close()
    except Exception:  # a failed simulator may fail again on close; the episode is already recorded
        pass


def episode_config(scenario: str, dataset_dir: str | Path | None = None, agents: str | None = None,
                   duration: float | None = None, split: str = "test",
                   env_config: Mapping[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """The env id and config of a scenario's episodes for figures (the test split, as evaluation uses).

    :param duration: episode time limit (s); the env's default when ``None``.
    :param env_config: env config keys over the scenario's (e.g. ``controllers``: another bank).
    :raises ScenarioError: an unknown scenario.
    """
    env_id = env_id_for(scenario, dataset_dir)
    load_scenario(scenario, dataset_dir)  # an unknown scenario of a dataset folder fails here, before any env
    config = {**env_config_for(scenario, dataset_dir, agents, env_config), "split": split}
    if duration is not None:
        config["duration"] = float(duration)
    return env_id, config


def rollout_policies(scenario: str, policies: str | Sequence[str], seed: int, dataset_dir: str | Path | None = None,
                     agents: str | None = None, duration: float | None = None, render: bool = False,
                     progress: bool = False, env_config: Mapping[str, Any] | None = None) -> list[EpisodeRecord]:
    """Run every policy on the same episode (``reset(seed=seed)`` of the scenario's test split), in this process.

    Policies that need the same env config share one environment; each environment is closed before the next
    is made.

    :param scenario: a bundled scenario, or one of ``dataset_dir``.
    :param policies: comma-separated names or a list: ``hctrl:MODEL.zip``, ``cilqr:K``, ``random``, ``sumo``.
    :param seed: the episode's reset seed.
    :param dataset_dir: an INTERACTION dataset folder, or ``None`` for the bundled scenarios.
    :param agents: ``replay`` or ``reactive`` traffic (the env's default when ``None``).
    :param duration: episode time limit (s), the env's default when ``None``.
    :param render: keep ``rgb_array`` frames.
    :param progress: show the policy and its step count on stderr while the episodes run.
    :param env_config: env config keys over the scenario's (``controllers``: the bank the policies choose from).
    :raises PolicyError, ScenarioError, ConfigError: bad input (names are checked before any env starts).
    """
    names = split_policy_names(policies if isinstance(policies, str) else ",".join(policies))
    env_id, config = episode_config(scenario, dataset_dir, agents, duration, env_config=env_config)
    render_mode = "rgb_array" if render else None
    records: list[EpisodeRecord] = []
    bar = Progress(TextColumn("{task.description}"), TextColumn("step {task.completed:.0f}"),
                   console=Console(stderr=True), disable=not progress, transient=True)
    env = make_env(env_id, config, render_mode=render_mode)
    overrides: dict[str, Any] = {}
    try:
        # Every policy is built (and a model checked against the env's spaces) before the first episode runs.
        made = {name: _policy(name, env) for name in names}
        with bar:
            for name, policy in made.items():
                if dict(policy.env_config) != overrides:
                    env.close()
                    overrides = dict(policy.env_config)
                    env = make_env(env_id, {**config, **overrides}, render_mode=render_mode)
                task = bar.add_task(f"{name}, seed {seed}", total=None)
                records.append(rollout(env, policy, seed, name, render=render,
                                       on_step=lambda k, task=task: bar.update(task, completed=k)))
                bar.remove_task(task)
    finally:
        env.close()
    return records


def _policy(name: str, env: gym.Env) -> Policy:
    return make_policy(name, env.observation_space, env.action_space, controller_index(env))
