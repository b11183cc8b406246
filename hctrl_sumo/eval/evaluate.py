"""Evaluation: every policy on the same seeded episodes, journaled so that a killed run resumes, then tabled.

Episode ``i`` of every policy is ``env.reset(seed=seed + i)``, so recording, start frame, task and ego noise
match across policies. Each finished episode is appended to the policy's journal
(:mod:`~hctrl_sumo.eval.journal`); a run started again on the same folder skips the episodes found there.
An episode whose simulator fails (:class:`~hctrl_sumo.errors.SimulationError`) is recorded as failed with that
reason, and the next episode gets a fresh environment. With ``jobs`` > 1, that many workers (threads, each
driving its own simulator process) run at once, handed episodes by a :class:`~hctrl_sumo.eval.schedule.Scheduler`
(a helper on a policy runs a shallow copy of it, which ``reset`` makes independent). Which worker runs which
episode changes nothing recorded: journals are put in episode order at the end.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import json
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import gymnasium as gym
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from hctrl_sumo.agents.env_factory import SubprocessEnv, controller_index, env_config_for, env_id_for, make_env
from hctrl_sumo.agents.policies import ALL_FIXED, Policy, make_policies, split_policy_names
from hctrl_sumo.cluster import check_engine
from hctrl_sumo.errors import ConfigError, PolicyError, SimulationError
from hctrl_sumo.eval.journal import JOURNAL_DIR, Journal
from hctrl_sumo.eval.metrics import EpisodeMetrics, aggregate, failed_episode
from hctrl_sumo.eval.objective import evaluation_gammas
from hctrl_sumo.eval.paired import default_reference, paired_comparison
from hctrl_sumo.eval.rollout import Stopped, close_quietly, env_key, run_episode
from hctrl_sumo.eval.schedule import Scheduler
from hctrl_sumo.eval.table import print_results, write_results
from hctrl_sumo.fileio import check_folder
from hctrl_sumo.planning.threads import cpu_share, process_cpus

SPLITS = ("test", "train")
"""Splits ``evaluate_scenario`` runs: test (reported), train (episodes of the training recordings, for choosing)."""


class _Worker:
    """One worker's loop: claim an episode, run it on the worker's own env, journal it. The env is kept from one
    policy to the next where they need the same one (:func:`~hctrl_sumo.eval.rollout.env_key`)."""

    def __init__(self, make_env: Callable[[Mapping[str, Any]], gym.Env], policies: Mapping[str, Policy],
                 seed: int, journals: Mapping[str, Journal], done: dict[str, dict[int, EpisodeMetrics]],
                 scheduler: Scheduler, advance: Callable[[], None]) -> None:
        self.make_env, self.policies, self.seed = make_env, policies, seed
        self.journals, self.done, self.scheduler, self.advance = journals, done, scheduler, advance

    def __call__(self) -> None:
        env: gym.Env | None = None
        key: str | None = None
        current: str | None = None
        policy: Policy | None = None
        stop = self.scheduler.stop
        try:
            while (claim := self.scheduler.claim(current)) is not None:
                if claim.name != current:
                    current = claim.name
                    policy = self.policies[current] if claim.first else copy.copy(self.policies[current])
                    if env is not None and env_key(policy) != key:
                        env.close()
                        env = None
                assert policy is not None
                i, seed = claim.episode, self.seed + claim.episode
                try:
                    if env is None:
                        env, key = self.make_env(dict(policy.env_config)), env_key(policy)
                    record = run_episode(env, policy, i, seed, self.scheduler.stop)
                except SimulationError as exc:  # the simulator did not start
                    record = failed_episode(i, seed, f"simulation error: {exc}")
                except Stopped:
                    return
                if stop.is_set():  # stopping: the episode's end may be the stop's doing (a simulator gone)
                    return
                if record.failed and env is not None:  # the simulator may be in any state: start afresh
                    close_quietly(env)
                    env = None
                with self.scheduler.lock:
                    self.journals[current].append(record)
                    self.done[current][i] = record
                    self.advance()
        finally:
            if env is not None:
                if stop.is_set():
                    close_quietly(env)
                else:
                    env.close()
            self.scheduler.leave(current)


def evaluate(
    make_env: Callable[[Mapping[str, Any]], gym.Env],
    policies: Mapping[str, Policy],
    episodes: int,
    seed: int,
    out_dir: str | Path,
    resume: bool = True,
    progress: bool = True,
    meta: Mapping[str, Any] | None = None,
    title: str | None = None,
    jobs: int | None = 1,
    reference: str | None = None,
    engine: str = "local",
    address: str | None = None,
    actors: Any = None,
) -> dict[str, dict[str, Any]]:
    """Run every policy on episodes ``reset(seed=seed + i)``, ``i < episodes``; write and return the table.

    :param make_env: builds the evaluation env from a policy's config overrides (``policy.env_config``, e.g.
        ``{"ego_driver": "sumo"}``; ``{}`` for most). It should set the test split itself.
    :param policies: name (as written on the command line) -> policy, in table order; a policy's optional
        ``identity`` attribute (a model's hash) is journaled and checked on resume.
    :param episodes: episodes per policy.
    :param seed: seed of episode 0.
    :param out_dir: gets ``episodes/*.jsonl`` journals and ``results.{md,csv,json}``.
    :param resume: keep the episodes already journaled in ``out_dir`` (else start the journals afresh).
    :param progress: show a progress bar on stderr.
    :param meta: extra top-level keys of ``results.json`` (``episodes`` and ``seed`` are always there); they
        name the episodes (scenario, split, traffic), so journals of other episodes are refused on resume.
    :param title: heading of the Markdown table.
    :param jobs: episodes run at once, each worker in its own thread: one per policy first, then more on the
        policies with the most episodes left. The envs ``make_env`` builds must then be able to run side by side
        (one process each, as :func:`evaluate_scenario`'s), and a policy's per-episode state must be set in its
        ``reset`` (helpers use shallow copies). The journals, the table and every episode are the same for any
        ``jobs``. With the Ray engine: the actors (default: the cluster's CPUs).
    :param reference: the policy every other one is compared with on the same episodes
        (:mod:`~hctrl_sumo.eval.paired`; written into the three results files); default the best ``cilqr:K``
        policy by mean return, none when there is no such policy.
    :param engine: ``local`` (threads here) or ``ray`` (:mod:`hctrl_sumo.eval.ray_engine`: actors that each hold
        one env; ``make_env`` and the policies are sent to them). The journals and the table are the same.
    :param address: with the Ray engine, the cluster to join (see :func:`~hctrl_sumo.cluster.ray_session`).
    :param actors: with the Ray engine, actors already started for ``make_env``
        (:func:`~hctrl_sumo.eval.ray_engine.start_actors`); default: started here.
    :return: name -> aggregate row (see :func:`~hctrl_sumo.eval.metrics.aggregate`), its discounted return at the
        policy's gamma (:func:`~hctrl_sumo.eval.objective.evaluation_gammas`).
    :raises ConfigError: journals in ``out_dir`` from another seed, model or set of episodes (``meta``).
    :raises PolicyError: a ``reference`` that is not among ``policies``.
    """
    out = check_output(episodes, out_dir)
    check_reference(reference, policies)
    (out / JOURNAL_DIR).mkdir(parents=True, exist_ok=True)
    journals = {name: Journal(out, name, seed, getattr(policy, "identity", None), meta)
                for name, policy in policies.items()}
    done = {name: journal.open(resume) for name, journal in journals.items()}
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   console=Console(stderr=True), disable=not progress, transient=True)
    job = bar.add_task("evaluating", total=None)
    scheduler = Scheduler({name: [i for i in range(episodes) if i not in done[name]] for name in policies},
                          on_running=lambda names: bar.update(job, description=", ".join(names)))
    bar.update(job, total=scheduler.total)
    worker = _Worker(make_env, policies, seed, journals, done, scheduler, advance=lambda: bar.advance(job))
    with bar:
        if engine == "ray":
            from hctrl_sumo.cluster import ray_session
            from hctrl_sumo.eval.ray_engine import run_on_ray

            def journal(name: str, record: EpisodeMetrics) -> None:
                journals[name].append(record)
                done[name][record.episode] = record
                bar.advance(job)

            with ray_session(address):
                run_on_ray(make_env, policies, [(n, i, seed + i) for n in policies
                                                for i in range(episodes) if i not in done[n]], journal, jobs,
                           actors)
        elif jobs is None or jobs <= 1:
            worker()
        else:
            _run_side_by_side(worker, jobs, scheduler)
    for journal in journals.values():
        journal.sort()
    records = {name: [done[name][i] for i in range(episodes)] for name in policies}
    gammas = evaluation_gammas(policies)
    results = {name: aggregate(records[name], gammas[name]) for name in policies}
    reference = reference or default_reference(results)
    paired = paired_comparison(records, reference, gammas) if reference is not None else None
    write_results(results, out, meta={"episodes": episodes, "seed": seed, **(meta or {})}, title=title,
                  paired=paired)
    return results


def check_output(episodes: int, out_dir: str | Path) -> Path:
    """``out_dir`` as a path, once ``episodes`` and ``out_dir`` are known to be usable (nothing is created).

    :raises ConfigError: ``episodes`` is not positive.
    :raises OutputError: ``out_dir``, or a folder above it, is a file.
    """
    if episodes <= 0:
        raise ConfigError(f"episodes must be positive, got {episodes}")
    return check_folder(out_dir)


def check_reference(reference: str | None, policies: Any) -> None:
    """Check that a paired comparison's ``reference`` (if any) is one of ``policies`` (names).

    :raises PolicyError: it is not.
    """
    if reference is not None and reference not in policies:
        raise PolicyError(f"reference '{reference}' is not one of the policies evaluated ({', '.join(policies)})")


available_cpus = process_cpus
"""The CPUs this process may run on (:func:`hctrl_sumo.planning.threads.process_cpus`)."""


def _run_side_by_side(worker: Callable[[], None], jobs: int, scheduler: Scheduler) -> None:
    """``jobs`` threads running ``worker``; the first error (or Ctrl-C) stops the others after their current
    step, with their unfinished episodes left out of the journals, and is raised."""
    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="evaluate") as pool:
        futures = [pool.submit(worker) for _ in range(jobs)]
        try:
            for future in as_completed(futures):
                future.result()
        except BaseException:
            scheduler.stop.set()
            for future in futures:
                future.cancel()
            raise


@contextlib.contextmanager
def _engine(engine: str, address: str | None, make_env: Callable[[Mapping[str, Any]], gym.Env],
            jobs: int | None, describe: Callable[[gym.Env], Any]) -> Iterator[Any]:
    """With the Ray engine: Ray connected, and the episode actors started (or taken from those kept,
    :func:`~hctrl_sumo.eval.ray_engine.kept_actors`), so that they start while the policies are checked; else
    nothing."""
    if engine != "ray":
        yield None
        return
    from hctrl_sumo.cluster import ray_session
    from hctrl_sumo.eval.ray_engine import release_actors, start_actors

    with ray_session(address):
        actors = start_actors(make_env, jobs, describe)
        try:
            yield actors
        finally:
            release_actors(actors)  # stopped, unless the evaluation kept them (it released them first)


def evaluate_scenario(
    scenario: str,
    dataset_dir: str | Path | None,
    policies: str,
    episodes: int,
    seed: int,
    out_dir: str | Path,
    agents: str | None = None,
    progress: bool = True,
    show: bool = True,
    split: str = "test",
    env_config: Mapping[str, Any] | None = None,
    jobs: int | None = None,
    reference: str | None = None,
    fold: int | None = None,
    engine: str = "local",
    address: str | None = None,
) -> dict[str, Any]:
    """Evaluate comma-separated ``policies`` on a scenario's test split; return the results JSON object.

    ``split="train"`` runs episodes of the training recordings instead: the place to choose between models or
    planner settings, so that the test split is only ever used to report the choice.

    Every env runs in its own process, so a simulator that dies fails one episode, not the evaluation. Policy
    names and models are checked before anything is written.

    :param scenario: a bundled scenario, or one of ``dataset_dir``.
    :param dataset_dir: an INTERACTION dataset folder, or ``None``.
    :param policies: e.g. ``hctrl:runs/x/model.zip,cilqr:3,cilqr:9,random,sumo``.
    :param agents: ``replay`` or ``reactive`` traffic (the env's default when ``None``).
    :param show: print the table on stderr.
    :param env_config: further env config keys for every policy's env (``--env-config``), e.g. the observation
        a model was trained with; recorded in the results and journals, so journals of other configs are refused.
    :param jobs: episodes run at once (default: the CPUs this process may use), each with its own simulator
        process; the results do not depend on it.
    :param reference: the policy the others are compared with, episode by episode (see :func:`evaluate`);
        ``cilqr:all`` in ``policies`` names every controller of the bank.
    :param fold: leave-one-recording-out: this track-file number is the test split, the others train.
    :param engine: ``local`` or ``ray`` (see :func:`evaluate`).
    :param address: with the Ray engine, the cluster to join; ``None`` starts a local Ray.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before any output.
    """
    if split not in SPLITS:
        raise ConfigError(f"split: expected one of {', '.join(SPLITS)}, got {split!r}")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"jobs: expected a positive number of episodes at once, got {jobs}")
    check_engine(engine, address)
    check_output(episodes, out_dir)  # before the simulator that checks the policies starts
    env_id = env_id_for(scenario, dataset_dir)
    names = split_policy_names(policies)  # names and model files first: no simulator started for a typo
    if reference is not None and ALL_FIXED not in names:
        check_reference(reference, names)
    config = {**env_config_for(scenario, dataset_dir, agents, env_config, fold), "split": split}
    spare: list[gym.Env] = []  # the probe, for the local engine's first worker on an env of this config
    workers = available_cpus() if jobs is None else jobs
    threads = cpu_share(workers) if engine == "local" and workers > 1 else None  # each worker's share of CPUs

    def remote_env(overrides: Mapping[str, Any]) -> gym.Env:
        if not overrides:
            with contextlib.suppress(IndexError):
                return spare.pop()
        return SubprocessEnv(functools.partial(make_env, env_id, {**config, **overrides}), plan_threads=threads)

    meta = {"scenario": scenario, "env_id": env_id, "agents": agents, "split": split}
    if fold is not None:
        meta["fold"] = fold
    if env_config:
        meta["env_config"] = dict(env_config)
    what = ("" if split == "test" else f", {split} split") + ("" if fold is None else f", fold {fold:03d}")
    with _engine(engine, address, remote_env, jobs, controller_index) as actors:
        try:
            if actors is None:  # the probe's simulator is then the first worker's
                spare.append(SubprocessEnv(functools.partial(make_env, env_id, config), plan_threads=threads))
                observations, actions, index = (spare[0].observation_space, spare[0].action_space,
                                                spare[0].call(controller_index))
            else:  # the first actor's env, without a simulator here
                observations, actions, index = actors.describe()
            named = make_policies(policies, observations, actions, index)
            check_reference(reference, named)
            results = evaluate(remote_env, named, episodes, seed, out_dir, progress=progress, meta=meta,
                               title=f"{scenario}: {episodes} episodes, seed {seed}{what}",
                               jobs=available_cpus() if jobs is None and engine == "local" else jobs,
                               reference=reference, engine=engine, address=address, actors=actors)
        finally:
            for env in spare:
                env.close()
    written = json.loads((Path(out_dir) / "results.json").read_text(encoding="utf-8"))
    if show:
        print_results(results, title=f"{scenario} ({episodes} episodes, seed {seed}{what})",
                      paired=written.get("paired"))
    return written
