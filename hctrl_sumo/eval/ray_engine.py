"""Evaluation episodes on Ray: actors that each hold one simulator and run episode after episode.

The driver (the ``hctrl evaluate`` process) keeps the journals: it hands out (policy, episode, seed) tasks, one at
a time to each actor, and journals every record as it comes back, so the journals, the resume and the table are the
local engine's. An actor fetches the policies and the env builder once, at its first episode (they
travel with each task as references, not as the actor's constructor arguments, which Ray could not restore when
restarting the actor), and keeps its environment between episodes of the same env config. An actor whose process
dies (a node lost, a kill) is restarted by Ray, which runs its unfinished episode again there: each episode's
record comes back exactly once. Ctrl-C or an error stops the actors; the episodes journaled so far stay, and the
running ones are left out, as with the local engine.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from hctrl_sumo.agents.policies import Policy
from hctrl_sumo.cluster import cluster_cpus, import_ray
from hctrl_sumo.errors import EnvironmentCrash, HctrlError, SimulationError
from hctrl_sumo.eval.rollout import close_quietly, env_key, env_key_of, run_episode
from hctrl_sumo.eval.metrics import EpisodeMetrics, failed_episode

RESTARTS = 3
"""How often an actor (and the episode it was running) is started again after its process died."""


class EpisodeRunner:
    """A Ray actor's state: the policies and one environment, rebuilt only when the env config changes."""

    def __init__(self) -> None:
        self.make_env: Callable[[Mapping[str, Any]], gym.Env] | None = None
        self.policies: Mapping[str, Policy] | None = None
        self.env: gym.Env | None = None
        self.env_key: str | None = None

    def prepare(self, make_env: Callable[[Mapping[str, Any]], gym.Env]) -> None:
        """Build the env of the plain config (most policies'), before any episode: while the driver still checks
        the policies. An env that fails to build here is built again, and its error recorded, by the episode."""
        self.make_env = make_env
        try:
            self.env, self.env_key = make_env({}), env_key_of({})
        except (HctrlError, EnvironmentCrash):
            self.env = None

    def run(self, shared: Sequence[Any], name: str, episode: int, seed: int) -> tuple[str, EpisodeMetrics]:
        """Episode ``episode`` of policy ``name``, reset with ``seed``, with the name; a simulator that fails makes
        it a failed episode.

        :param shared: references to the env builder (as :func:`~hctrl_sumo.eval.evaluate.evaluate` takes it) and
            to the policies (name -> policy), fetched at the actor's first episode: its own copies.
        """
        if self.policies is None:
            self.make_env, self.policies = import_ray().get(list(shared))
        assert self.make_env is not None
        policy = self.policies[name]
        key = env_key(policy)
        if key != self.env_key and self.env is not None:
            self.env.close()
            self.env = None
        try:
            if self.env is None:
                self.env, self.env_key = self.make_env(dict(policy.env_config)), key
            record = run_episode(self.env, policy, episode, seed)
        except SimulationError as exc:  # the simulator did not start
            record = failed_episode(episode, seed, f"simulation error: {exc}")
        if record.failed and self.env is not None:  # the simulator may be in any state: start afresh
            close_quietly(self.env)
            self.env = None
        return name, record


@dataclass
class Actors:
    """Episode actors started ahead of their episodes (:func:`start_actors`), with the env builder they got."""

    handles: list[Any]
    make_env: Any
    """The builder's object reference."""


def start_actors(make_env: Callable[[Mapping[str, Any]], gym.Env], workers: int | None = None) -> Actors:
    """Start ``workers`` actors (default: the cluster's CPUs) in the connected Ray cluster, each building the env of
    the plain config at once, so that process start-up, imports and simulator start overlap the driver's own work.

    :param make_env: as for :func:`run_on_ray`.
    """
    ray = import_ray()
    actor_cls = ray.remote(num_cpus=1, max_restarts=RESTARTS, max_task_retries=RESTARTS)(EpisodeRunner)
    handles = [actor_cls.remote() for _ in range(workers or cluster_cpus())]
    ref = ray.put(make_env)
    for handle in handles:
        handle.prepare.remote(ref)
    return Actors(handles, ref)


def run_on_ray(
    make_env: Callable[[Mapping[str, Any]], gym.Env],
    policies: Mapping[str, Policy],
    tasks: Sequence[tuple[str, int, int]],
    on_record: Callable[[str, EpisodeMetrics], None],
    workers: int | None = None,
    actors: Actors | None = None,
) -> None:
    """Run ``tasks`` (policy name, episode, seed) on actors of the connected Ray cluster, then stop the actors.

    An actor that finishes an episode is handed the next one at once (before the finished one is journaled), one
    that needs the env it holds where there is one: a new env config (the ``sumo`` baseline's) starts a simulator.

    :param make_env: as for the local engine; it is sent to every actor (so it must pickle, as a closure does).
    :param policies: name -> policy, sent to every actor.
    :param on_record: called in this process with each finished episode, in the order they finish.
    :param workers: actors (default: the cluster's CPUs), never more than there are tasks.
    :param actors: actors started with :func:`start_actors` for ``make_env`` (then ``workers`` is ignored); default:
        started here.
    :raises HctrlError: a user error raised in an actor (its own class and message).
    """
    ray = import_ray()
    if actors is None:
        if not tasks:
            return
        actors = start_actors(make_env, min(len(tasks), workers or cluster_cpus()))
    handles = actors.handles[:len(tasks)]
    for handle in actors.handles[len(tasks):]:  # more actors than episodes left (a resumed run)
        ray.kill(handle)
    # put once; in a list, so that Ray hands the references over instead of fetching them for every task
    shared = [actors.make_env, ray.put(dict(policies))]
    keys = {name: env_key(policy) for name, policy in policies.items()}
    pending = list(tasks)
    holds = [env_key_of({})] * len(handles)  # the env config each actor has (or will have) an env of
    running: dict[Any, int] = {}  # a task's result -> its actor

    def hand_out(k: int) -> None:
        j = next((j for j, (name, _, _) in enumerate(pending) if keys[name] == holds[k]), 0)
        name, episode, seed = pending.pop(j)
        holds[k] = keys[name]
        running[handles[k].run.remote(shared, name, episode, seed)] = k

    try:
        for k in range(len(handles)):
            hand_out(k)
        while running:
            [done], _ = ray.wait(list(running), num_returns=1)
            k = running.pop(done)
            try:
                name, record = ray.get(done)
            except ray.exceptions.RayTaskError as exc:
                cause = exc.as_instanceof_cause()
                if isinstance(cause, HctrlError):
                    raise type(exc.cause)(str(exc.cause)) from None
                raise
            if pending:
                hand_out(k)
            on_record(name, record)
    finally:
        for handle in handles:
            ray.kill(handle)
