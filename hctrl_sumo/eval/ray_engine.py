"""Evaluation episodes on Ray: actors that each hold one simulator and run episode after episode.

The driver (the ``hctrl evaluate`` process) keeps the journals: it hands out (policy, episode, seed) tasks, one at a
time to each actor, and journals every record as it comes back, so the journals, the resume and the table are the
local engine's. It checks the policies against the first actor's env (its spaces and controller bank), so it starts
no simulator of its own, and a model's policy travels as its file's bytes, loaded only where it acts. An actor
fetches the env builder at its first episode and each policy at its first episode of that policy (they travel with
each task as references, not as the actor's constructor arguments, which Ray could not restore when restarting the
actor), and keeps its environment between episodes of the same env config. An actor is handed, where it can,
episodes of the policies it already holds, or of one no other actor has taken yet: a model's policy (torch and
stable-baselines3, seconds to import) is then loaded on as few actors as the work allows.

An actor whose process dies (a node lost, a kill) is restarted by Ray, which runs its unfinished episode again
there: each episode's record comes back exactly once. Ctrl-C or an error stops the actors; the episodes journaled
so far stay, and the running ones are left out, as with the local engine. After the last episode the actors stop,
or, inside :func:`kept_actors`, wait for the next evaluation.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import cloudpickle
import gymnasium as gym

from hctrl_sumo.agents.policies import Policy
from hctrl_sumo.cluster import cluster_cpus, import_ray
from hctrl_sumo.errors import EnvironmentCrash, HctrlError, SimulationError
from hctrl_sumo.eval.rollout import close_quietly, env_key, env_key_of, run_episode
from hctrl_sumo.eval.metrics import EpisodeMetrics, failed_episode
from hctrl_sumo.planning.threads import set_plan_threads

RESTARTS = 3
"""How often an actor (and the episode it was running) is started again after its process died."""


class EpisodeRunner:
    """A Ray actor's state: the evaluation it serves, the policies it has run there and one environment, rebuilt
    only when the env config or the env builder changes."""

    def __init__(self) -> None:
        set_plan_threads(1)  # the actor holds one CPU: its bank plans on it alone
        self.make_env: Callable[[Mapping[str, Any]], gym.Env] | None = None
        self.builder: str | None = None  # what the env builder is (the digest of its pickle)
        self.evaluation: str | None = None  # which evaluation (its builder's object id)
        self.policies: dict[str, Policy] = {}
        self.env: gym.Env | None = None
        self.env_key: str | None = None

    def _serve(self, builder: Any, digest: str) -> None:
        """Serve the evaluation whose env builder is the object ``builder`` (a reference) with pickle digest
        ``digest``: a new one (a kept actor's next evaluation) forgets the policies of the last, and closes its env
        unless the builder is the same (the same scenario and config: the env's reset makes each episode what it is
        on a fresh env, as between the policies of one evaluation)."""
        if builder.hex() == self.evaluation:
            return
        self.policies, self.evaluation = {}, builder.hex()
        if digest == self.builder:
            return
        if self.env is not None:
            close_quietly(self.env)
            self.env = self.env_key = None
        self.make_env, self.builder = import_ray().get(builder), digest

    def prepare(self, builder: Sequence[Any], digest: str, describe: Callable[[gym.Env], Any] | None = None
                ) -> tuple[gym.Space, gym.Space, Any] | Exception | None:
        """Build the env of the plain config (most policies'), before any episode, and say what it is: its
        observation and action spaces and ``env.call(describe)``, for the driver to check the policies against
        (without a simulator of its own). An env that fails to build is the error, and built again, and its error
        recorded, by each episode.

        :param builder: the reference to the env builder, in a list (so that Ray hands it over unfetched).
        :param digest: the SHA-256 of the builder's pickle.
        """
        self._serve(builder[0], digest)
        assert self.make_env is not None
        plain = env_key_of({})
        if self.env is not None and self.env_key != plain:
            close_quietly(self.env)
            self.env = None
        try:
            if self.env is None:
                self.env, self.env_key = self.make_env({}), plain
            if describe is None:
                return None
            return self.env.observation_space, self.env.action_space, self.env.call(describe)
        except (HctrlError, EnvironmentCrash) as exc:
            return exc

    def run(self, shared: Sequence[Any], name: str, episode: int, seed: int) -> tuple[str, EpisodeMetrics]:
        """Episode ``episode`` of policy ``name``, reset with ``seed``, with the name; a simulator that fails makes
        it a failed episode.

        :param shared: the reference to the env builder (as :func:`~hctrl_sumo.eval.evaluate.evaluate` takes it),
            its pickle's digest and the reference to the policy; each fetched the first time this actor needs it:
            its own copies.
        """
        builder, digest, policy_ref = shared
        self._serve(builder, digest)
        if name not in self.policies:
            self.policies[name] = import_ray().get(policy_ref)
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
    digest: str
    """The SHA-256 of the builder's pickle: an evaluation of the same builder keeps a kept actor's env."""
    described: Any = None
    """The first actor's :meth:`EpisodeRunner.prepare` result (a reference): what its env is."""
    released: bool = False

    def describe(self) -> tuple[gym.Space, gym.Space, Any]:
        """The plain env's observation space, action space and ``env.call(describe)`` (as :func:`start_actors` was
        given it), from the first actor, once it has built its env.

        :raises HctrlError: the env does not build (a bad config, a simulator that does not start).
        """
        found = import_ray().get(self.described)
        if isinstance(found, BaseException):
            raise found
        return found


class KeptActors:
    """Idle episode actors kept for the next evaluation: the evaluations run inside ``with pool:`` take them and give
    them back; :meth:`close` stops them. :func:`kept_actors` is the usual way in."""

    def __init__(self) -> None:
        self.idle: list[Any] = []
        self.job: str | None = None  # the Ray job (driver connection) they belong to
        self._outer: KeptActors | None = None

    def __enter__(self) -> KeptActors:
        global _keeping
        self._outer, _keeping = _keeping, self
        return self

    def __exit__(self, *exc: object) -> None:
        global _keeping
        _keeping, self._outer = self._outer, None

    def take(self, ray: ModuleType, n: int) -> list[Any]:
        """Up to ``n`` idle actors of the connected Ray session (those of an earlier session are gone)."""
        job = ray.get_runtime_context().get_job_id()
        if job != self.job:
            self.idle, self.job = [], job
        taken, self.idle = self.idle[:n], self.idle[n:]
        return taken

    def close(self) -> None:
        """Stop the idle actors."""
        idle, self.idle = self.idle, []
        ray = import_ray()
        if ray.is_initialized():
            for handle in idle:
                ray.kill(handle)


_keeping: KeptActors | None = None
"""Where finished evaluations leave their actors (inside a :class:`KeptActors` block), else ``None``."""


@contextlib.contextmanager
def kept_actors() -> Iterator[KeptActors]:
    """Keep the episode actors from one Ray-engine evaluation of the block to the next, and stop them at its end.

    Each evaluation otherwise starts its actors and stops them after its last episode: seconds of CPU per actor (a
    process, imports, a fork server, a model's torch) before its first episode. A script that runs evaluations one
    after another in one Ray session (folds, seeds, scenarios) pays that once in the block. Kept actors hold their
    CPUs between evaluations, so the block should not also run other Ray work that needs them (a Ray Tune sweep).
    An evaluation that fails or is interrupted stops its actors all the same.
    """
    pool = KeptActors()
    try:
        with pool:
            yield pool
    finally:
        pool.close()


def start_actors(make_env: Callable[[Mapping[str, Any]], gym.Env], workers: int | None = None,
                 describe: Callable[[gym.Env], Any] | None = None) -> Actors:
    """Start ``workers`` actors (default: the cluster's CPUs) in the connected Ray cluster, or take kept ones
    (:func:`kept_actors`), each building the env of the plain config at once, so that process start-up, imports
    and simulator start overlap the driver's own work.

    :param make_env: as for :func:`run_on_ray`.
    :param describe: called in the first actor's env (``env.call``) for :meth:`Actors.describe`.
    """
    ray = import_ray()
    n = workers or cluster_cpus()
    actor_cls = ray.remote(num_cpus=1, max_restarts=RESTARTS, max_task_retries=RESTARTS)(EpisodeRunner)
    handles = _keeping.take(ray, n) if _keeping is not None else []
    handles += [actor_cls.remote() for _ in range(n - len(handles))]
    ref, digest = ray.put(make_env), hashlib.sha256(cloudpickle.dumps(make_env)).hexdigest()
    described = [handle.prepare.remote([ref], digest, describe if k == 0 else None)
                 for k, handle in enumerate(handles)]
    return Actors(handles, ref, digest, described[0])


def release_actors(actors: Actors, reusable: bool = False) -> None:
    """Done with ``actors``: kept for the next evaluation where they are ``reusable`` (idle, after a finished
    evaluation) inside :func:`kept_actors`, else stopped. Only the first call acts."""
    if actors.released:
        return
    actors.released = True
    if reusable and _keeping is not None:
        _keeping.idle.extend(actors.handles)
        return
    ray = import_ray()
    for handle in actors.handles:
        ray.kill(handle)


def run_on_ray(
    make_env: Callable[[Mapping[str, Any]], gym.Env],
    policies: Mapping[str, Policy],
    tasks: Sequence[tuple[str, int, int]],
    on_record: Callable[[str, EpisodeMetrics], None],
    workers: int | None = None,
    actors: Actors | None = None,
) -> None:
    """Run ``tasks`` (policy name, episode, seed) on actors of the connected Ray cluster, then release them
    (:func:`release_actors`).

    An actor that finishes an episode is handed the next one at once (before the finished one is journaled), one
    that needs the env it holds where there is one (a new env config, the ``sumo`` baseline's, starts a simulator),
    and among those one of a policy it holds, else of a policy no actor has taken yet (each policy's first episode
    on an actor loads it there).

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
    handles = actors.handles[:len(tasks)]  # more actors than episodes left (a resumed run): the others wait
    # each put once; in a list, so that Ray hands the references over instead of fetching them for every task
    shared = {name: [actors.make_env, actors.digest, ray.put(policy)] for name, policy in policies.items()}
    keys = {name: env_key(policy) for name, policy in policies.items()}
    pending: dict[str, deque[tuple[int, int, int]]] = {}  # policy -> its tasks left (order, episode, seed)
    for order, (name, episode, seed) in enumerate(tasks):
        pending.setdefault(name, deque()).append((order, episode, seed))
    holds = [env_key_of({})] * len(handles)  # the env config each actor has (or will have) an env of
    loaded: list[set[str]] = [set() for _ in handles]  # the policies each actor holds (or will hold)
    running: dict[Any, int] = {}  # a task's result -> its actor

    def hand_out(k: int) -> None:
        taken = set().union(*loaded)  # the policies handed to any actor

        def preference(name: str) -> tuple[int, int]:
            same_env = keys[name] == holds[k]
            return 2 * same_env + (name in loaded[k] or name not in taken), -pending[name][0][0]

        name = max(pending, key=preference)
        _, episode, seed = pending[name].popleft()
        if not pending[name]:
            del pending[name]
        holds[k] = keys[name]
        loaded[k].add(name)
        running[handles[k].run.remote(shared[name], name, episode, seed)] = k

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
    except BaseException:
        release_actors(actors)
        raise
    release_actors(actors, reusable=True)
