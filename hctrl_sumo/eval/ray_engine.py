"""Evaluation episodes on Ray: actors that each hold one simulator and run episode after episode.

The driver (the ``hctrl evaluate`` process) keeps the journals: it hands out (policy, episode, seed) tasks through
Ray's :class:`~ray.util.ActorPool` and journals every record as it comes back, so the journals, the resume and the
table are the local engine's. An actor fetches the policies and the env builder once, at its first episode (they
travel with each task as references, not as the actor's constructor arguments, which Ray could not restore when
restarting the actor), and keeps its environment between episodes of the same env config. An actor whose process
dies (a node lost, a kill) is restarted by Ray, which runs its unfinished episode again there: each episode's
record comes back exactly once. Ctrl-C or an error stops the actors; the episodes journaled so far stay, and the
running ones are left out, as with the local engine.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym

from hctrl_sumo.agents.policies import Policy
from hctrl_sumo.cluster import cluster_cpus, import_ray
from hctrl_sumo.errors import HctrlError, SimulationError
from hctrl_sumo.eval.rollout import close_quietly, run_episode
from hctrl_sumo.eval.metrics import EpisodeMetrics, failed_episode

RESTARTS = 3
"""How often an actor (and the episode it was running) is started again after its process died."""


class EpisodeRunner:
    """A Ray actor's state: the policies and one environment, rebuilt only when the env config changes."""

    def __init__(self) -> None:
        self.make_env: Callable[[Mapping[str, Any]], gym.Env] | None = None
        self.policies: Mapping[str, Policy] = {}
        self.env: gym.Env | None = None
        self.env_key: str | None = None

    def run(self, shared: Sequence[Any], name: str, episode: int, seed: int) -> tuple[str, EpisodeMetrics]:
        """Episode ``episode`` of policy ``name``, reset with ``seed``, with the name; a simulator that fails makes
        it a failed episode.

        :param shared: references to the env builder (as :func:`~hctrl_sumo.eval.evaluate.evaluate` takes it) and
            to the policies (name -> policy), fetched at the actor's first episode: its own copies.
        """
        if self.make_env is None:
            self.make_env, self.policies = import_ray().get(list(shared))
        policy = self.policies[name]
        key = json.dumps(dict(policy.env_config), sort_keys=True)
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


def run_on_ray(
    make_env: Callable[[Mapping[str, Any]], gym.Env],
    policies: Mapping[str, Policy],
    tasks: Sequence[tuple[str, int, int]],
    on_record: Callable[[str, EpisodeMetrics], None],
    workers: int | None = None,
) -> None:
    """Run ``tasks`` (policy name, episode, seed) on actors of the connected Ray cluster.

    :param make_env: as for the local engine; it is sent to every actor (so it must pickle, as a closure does).
    :param policies: name -> policy, sent to every actor.
    :param on_record: called in this process with each finished episode, in the order they finish.
    :param workers: actors (default: the cluster's CPUs), never more than there are tasks.
    :raises HctrlError: a user error raised in an actor (its own class and message).
    """
    if not tasks:
        return
    ray = import_ray()
    from ray.util import ActorPool

    n = min(len(tasks), workers or cluster_cpus())
    actor_cls = ray.remote(num_cpus=1, max_restarts=RESTARTS, max_task_retries=RESTARTS)(EpisodeRunner)
    # put once; in a list, so that Ray hands the references over instead of fetching them for every task
    shared = [ray.put(make_env), ray.put(dict(policies))]
    actors = [actor_cls.remote() for _ in range(n)]
    pool = ActorPool(actors)
    try:
        for name, episode, seed in tasks:
            pool.submit(lambda actor, task: actor.run.remote(shared, *task), (name, episode, seed))
        while pool.has_next():
            try:
                name, record = pool.get_next_unordered()
            except ray.exceptions.RayTaskError as exc:
                cause = exc.as_instanceof_cause()
                if isinstance(cause, HctrlError):
                    raise type(exc.cause)(str(exc.cause)) from None
                raise
            on_record(name, record)
    finally:
        for actor in actors:
            ray.kill(actor)
