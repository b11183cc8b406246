"""Training a coordinator with (Double) DQN: vectorised envs, checkpoints, resume, evaluation during training.

Layout of a run folder ``out_dir``::

    run.toml           the run spec ([run] table, loadable with load_run_spec)
    run.json           env id, env config, total steps, n_envs, seed (what --resume needs)
    command.txt        the command line of each invocation (the first one started the run)
    checkpoints/       rl_model_<N>_steps.zip, rl_model_replay_buffer_<N>_steps.pkl (SB3's names), latest.json
                       naming them (every spec.checkpoint_every steps)
    evaluations.csv    timesteps, mean return, completion and collision rates on the training split (seeded
                       episodes of their own, eval_seed + i): the test split stays out of every choice
    evaluations.npz    the same evaluations as SB3's EvalCallback writes them (per-episode returns and lengths)
    best_model.zip     the model of the evaluation with the highest mean return (on the training split)
    monitor/           per-env episode logs (stable-baselines3 Monitor)
    tb/                TensorBoard logs
    model.zip          the final model, written when the requested total is reached
"""

from __future__ import annotations

import functools
import json
import math
import shlex
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from hctrl_sumo.agents.callbacks import (EVAL_COLUMNS, AtomicCheckpointCallback, SeededEvalCallback, greedy_episode,
                                         latest_checkpoint, read_evaluations_csv, save_checkpoint, save_model)
from hctrl_sumo.agents.ddqn import DoubleDQN, DuelingDQNPolicy
from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env
from hctrl_sumo.agents.exploration import with_held_exploration
from hctrl_sumo.agents.masking import MaskedDoubleDQN, masked_kwargs
from hctrl_sumo.agents.monitor import StopOnOutputError, WholeLineMonitor
from hctrl_sumo.agents.runspec import RunSpec, load_run_spec, run_spec_toml
from hctrl_sumo.envs.config import EnvConfig
from hctrl_sumo.errors import ConfigError, SimulationError
from hctrl_sumo.fileio import atomic_write_json, atomic_write_text, check_folder, check_input, json_text, make_folder
from hctrl_sumo.planning.bank import bank_record
from hctrl_sumo.planning.threads import cpu_share, set_plan_threads

ALGOS: dict[str, type[DQN]] = {"ddqn": DoubleDQN, "dqn": DQN}


class RestartOnSimulationError(gym.Wrapper):
    """Rebuilds the environment when its simulator fails mid-episode, ending that episode as truncated.

    The failed transition is reported with reward 0, ``truncated=True`` and ``info["end"]`` set to the
    error, so a vectorised training run goes on instead of losing every worker.

    :param env_fn: builds a fresh environment.
    """

    def __init__(self, env_fn: Callable[[], gym.Env]) -> None:
        super().__init__(env_fn())
        self._env_fn = env_fn
        self.restarts = 0

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        try:
            return self.env.step(action)
        except SimulationError as exc:
            self.env.close()
            self.env = self._env_fn()
            self.restarts += 1
            obs, _ = self.env.reset()
            return obs, 0.0, False, True, {"end": f"simulation error: {exc}", "crashed": False,
                                            "completed": False}


def _worker_env(env_id: str, config: Mapping[str, Any] | None, monitor_file: str) -> gym.Env:
    return WholeLineMonitor(RestartOnSimulationError(lambda: make_env(env_id, config)), monitor_file)


EnvChoice = tuple[str, Mapping[str, Any] | None]
"""An env id and its config."""


def _vec_env(envs: Sequence[EnvChoice], n_envs: int, monitor_prefix: Path) -> VecEnv:
    """``n_envs`` envs, env ``rank`` of ``envs[rank % len(envs)]`` (one scenario after the other)."""
    make_folder(monitor_prefix.parent)

    def env_fn(rank: int) -> Callable[[], gym.Env]:
        return lambda: _worker_env(*envs[rank % len(envs)], f"{monitor_prefix}.env{rank}")

    if n_envs == 1:
        return DummyVecEnv([env_fn(0)])
    # one simulator per process when parallel (libsumo allows one simulation per process); each process plans on
    # its share of the CPUs (plan features, plan masks)
    share = cpu_share(n_envs)
    return SubprocVecEnv([functools.partial(_planning_on, share, env_fn(rank)) for rank in range(n_envs)])


def _planning_on(threads: int, env_fn: Callable[[], gym.Env]) -> gym.Env:
    """``env_fn()`` in an env process whose bank plans on ``threads`` threads."""
    set_plan_threads(threads)
    return env_fn()


def _algo_kwargs(spec: RunSpec) -> dict[str, Any]:
    return {
        "learning_rate": spec.learning_rate, "buffer_size": spec.buffer_size, "learning_starts": spec.learning_starts,
        "batch_size": spec.batch_size, "gamma": spec.gamma, "train_freq": spec.train_freq,
        "gradient_steps": spec.gradient_steps, "n_steps": spec.n_steps,
        "target_update_interval": spec.target_update_interval, "exploration_fraction": spec.exploration_fraction,
        "exploration_initial_eps": spec.exploration_initial_eps,
        "exploration_final_eps": spec.exploration_final_eps, "max_grad_norm": spec.max_grad_norm,
        "policy_kwargs": {"net_arch": list(spec.hidden_layers)},
        **(masked_kwargs(spec.n_steps, spec.gamma) if spec.action_mask != "none" else {}),
    }


def with_action_mask(env_config: Mapping[str, Any] | None, mask: str) -> dict[str, Any]:
    """``env_config`` with ``[action] mask = mask``: what a masked run (run spec ``action_mask``) trains in."""
    config = dict(env_config or {})
    config["action"] = {**dict(config.get("action") or {}), "mask": mask}
    return config


def _run_record(env_id: str, env_config: Mapping[str, Any] | None, timesteps: int, n_envs: int,
                seed: int, more_envs: Sequence[EnvChoice] = ()) -> dict[str, Any]:
    record = {"env_id": env_id, "env_config": None if env_config is None else dict(env_config),
              "timesteps": timesteps, "n_envs": n_envs, "seed": seed}
    if more_envs:
        record["more_envs"] = [[i, None if c is None else dict(c)] for i, c in more_envs]
    return record


def _check_envs(envs: Sequence[EnvChoice], n_envs: int) -> None:
    """Each env (of several scenarios) builds, and all have the same spaces (one model acts in all of them).

    :raises ConfigError: fewer envs than scenarios, or a number of envs that gives them unequal shares; spaces
        that differ.
    """
    if len(envs) > 1 and n_envs % len(envs):
        raise ConfigError(f"n_envs {n_envs}: one coordinator for {len(envs)} scenarios needs a multiple of "
                          f"{len(envs)} envs (one env per scenario or more, the same number each)")
    spaces = []
    for env_id, config in envs:  # a bad config raised in a SubprocVecEnv worker would only show as a broken pipe
        probe = SubprocessEnv(functools.partial(make_env, env_id, config))
        spaces.append((probe.observation_space, probe.action_space))
        probe.close()
    for (env_id, config), space in zip(envs[1:], spaces[1:]):
        if space != spaces[0]:
            raise ConfigError(f"{env_id} ({(config or {}).get('scenario', 'its scenario')}): observation and "
                              f"action spaces {space} differ from the first scenario's {spaces[0]}")


def load_run(out_dir: str | Path) -> dict[str, Any]:
    """The stored arguments of the run in ``out_dir`` (``run.json``), for resuming it.

    :raises ConfigError: ``out_dir`` holds no training run.
    """
    path = Path(out_dir) / "run.json"
    if not path.is_file():
        raise ConfigError(f"{out_dir}: not a training run folder (no run.json)")
    return json.loads(path.read_text())


def _check_same_run(out: Path, record: dict[str, Any], spec: RunSpec) -> None:
    stored = load_run(out)
    for key in ("env_id", "env_config", "n_envs", "seed", "more_envs"):
        if stored.get(key) != record.get(key):
            raise ConfigError(f"{out}/run.json: {key} is {stored.get(key)!r}, the resumed run asks for "
                              f"{record.get(key)!r}")
    if (out / "run.toml").read_text() != run_spec_toml(spec):
        raise ConfigError(f"{out}/run.toml: the resumed run's spec differs from the one the run started with")


def train(
    env_id: str,
    env_config: Mapping[str, Any] | None,
    spec: RunSpec,
    timesteps: int,
    n_envs: int,
    seed: int,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    eval_env_config: Mapping[str, Any] | None = None,
    command: str | None = None,
    device: str = "cpu",
    more_envs: Sequence[EnvChoice] = (),
    after_evaluation: Callable[[Mapping[str, Any]], None] | None = None,
    init: str | Path | None = None,
) -> Path:
    """Train a coordinator on ``env_id`` until ``timesteps`` environment steps in total; return ``model.zip``.

    :param env_id: gymnasium id (``hctrl/Roundabout-v0``, ...), made with ``gymnasium.make(env_id, config=...)``.
    :param env_config: the training env's config (``None``: make without a config).
    :param spec: hyperparameters; ``spec.algo`` picks Double DQN or DQN.
    :param timesteps: total environment steps of the run, counted over all envs (resumed runs included).
    :param n_envs: parallel envs; each in its own process when > 1.
    :param seed: seeds the algorithm, the exploration and the envs (env ``i`` gets ``seed + i``).
    :param out_dir: the run folder (layout in the module docstring).
    :param resume: continue the run in ``out_dir`` from its last checkpoint, keeping its step count (from step 0
        when it was stopped before its first checkpoint).
    :param progress: show a progress bar.
    :param eval_env_config: config of the evaluation env; default ``env_config`` with ``split = "train"`` (the
        choice of ``best_model.zip`` is made there; the test split only reports).
    :param command: the command line recorded in ``command.txt`` (default: this process's argv).
    :param device: torch device; ``cpu`` keeps a one-env run deterministic for a fixed seed.
    :param more_envs: further (env id, config) pairs, e.g. other scenarios: one coordinator learns in all of
        them, env ``i`` of the vector env being of the ``i % (1 + len(more_envs))``-th; ``n_envs`` must be a
        multiple of their number. Evaluations during training run on ``env_id``.
    :param after_evaluation: called with each evaluation's row (the columns of ``evaluations.csv``) once it is
        written, e.g. to report it to Ray Tune.
    :param init: a model (``model.zip``) whose network weights, online and target, the run starts from
        (fine-tuning; the replay buffer starts empty, the spec's schedule from its start); its network must be
        the spec's.
    :raises ConfigError: a fresh run into a folder that already holds one, a resume with other arguments than
        the run started with; scenarios whose spaces differ.
    """
    if timesteps <= 0 or n_envs <= 0:
        raise ConfigError(f"timesteps and n_envs must be positive, got {timesteps} and {n_envs}")
    if init is not None:  # before any folder or simulator is made
        check_input(init, ConfigError, "model file")
    out = check_folder(out_dir)
    ckpt_dir = out / "checkpoints"
    if spec.action_mask != "none":
        env_config = with_action_mask(env_config, spec.action_mask)
        more_envs = [(i, with_action_mask(c, spec.action_mask)) for i, c in more_envs]
        eval_env_config = None if eval_env_config is None else with_action_mask(eval_env_config, spec.action_mask)
    record = _run_record(env_id, env_config, timesteps, n_envs, seed, more_envs)
    if init is not None:
        record["init"] = str(init)
    record = json.loads(json_text(record))  # as stored
    envs: list[EnvChoice] = [(env_id, env_config), *more_envs]
    command = command if command is not None else shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])
    checkpoint = latest_checkpoint(ckpt_dir) if resume else None
    if resume:
        _check_same_run(out, record, spec)
    elif (out / "run.json").exists():
        raise ConfigError(f"{out}: already holds a training run; resume it or choose another folder")
    start = 0 if checkpoint is None else int(checkpoint["num_timesteps"])
    if start >= timesteps and (out / "model.zip").is_file():
        return out / "model.zip"
    created = not out.exists()
    cls = MaskedDoubleDQN if spec.action_mask != "none" else with_held_exploration(ALGOS[spec.algo],
                                                                                   spec.exploration_hold)
    # The coordinator's MLP is small: one torch thread per process is faster than several fighting over the
    # cores that the environments (one SUMO and one planner each) need.
    torch.set_num_threads(1)
    venv: VecEnv | None = None
    evaluation: SeededEvalCallback | None = None
    try:
        try:
            if spec.eval_every > 0:
                eval_config = eval_env_config if eval_env_config is not None else {**(env_config or {}),
                                                                                   "split": "train"}
                eval_fn = functools.partial(SubprocessEnv, functools.partial(make_env, env_id, eval_config))
                evaluation = SeededEvalCallback(eval_fn, spec.eval_episodes, spec.eval_every, spec.eval_seed, out,
                                                start, after=after_evaluation)
            if n_envs > 1 or more_envs:
                _check_envs(envs, n_envs)
            venv = _vec_env(envs, n_envs, out / "monitor" / f"from{start}")
            if checkpoint is None:
                policy = DuelingDQNPolicy if spec.dueling else "MlpPolicy"
                model = cls(policy, venv, tensorboard_log=str(out / "tb"), seed=seed, device=device,
                            **_algo_kwargs(spec))
                # saved in the model's file: evaluation refuses it in an env with another bank, naming both
                model.bank = bank_record((env_config or {}).get("controllers", EnvConfig().controllers))
                if init is not None:
                    _start_from(model, Path(init))
            else:
                model = cls.load(ckpt_dir / checkpoint["model"], env=venv, device=device,
                                 tensorboard_log=str(out / "tb"))
                model.load_replay_buffer(ckpt_dir / checkpoint["replay_buffer"])
                model.set_random_seed(seed + start)  # a resumed run is deterministic too
        except BaseException:
            if created:  # a run that could not start leaves nothing behind
                shutil.rmtree(out, ignore_errors=True)
            raise
        if resume:
            atomic_write_json(out / "run.json", record)
            atomic_write_text(out / "command.txt", (out / "command.txt").read_text() + command + "\n")
        else:
            atomic_write_text(out / "run.toml", run_spec_toml(spec))
            atomic_write_json(out / "run.json", record)
            atomic_write_text(out / "command.txt", command + "\n")
        callbacks: list[BaseCallback] = [StopOnOutputError(),
                                         AtomicCheckpointCallback(spec.checkpoint_every, ckpt_dir)]
        if evaluation is not None:
            callbacks.append(evaluation)
        model.learn(timesteps - start, callback=callbacks, reset_num_timesteps=checkpoint is None,
                    tb_log_name="run", progress_bar=progress)
        if evaluation is not None and evaluation.last_timesteps != model.num_timesteps:
            evaluation.evaluate_now()
        save_checkpoint(model, ckpt_dir)
        save_model(model, out / "model.zip")
    finally:
        if venv is not None:
            venv.close()
        if evaluation is not None:
            evaluation.close()
    return out / "model.zip"


def _start_from(model: DQN, path: Path) -> None:
    """Give ``model`` the online and target network weights of the model saved at ``path``.

    :raises ConfigError: an unreadable file, or a network of another shape.
    """
    try:
        _, params, _ = load_from_zip_file(path, device=model.device, print_system_info=False)
        model.policy.load_state_dict(params["policy"])
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise ConfigError(f"{path}: its network is not the run spec's ({reason})") from None


def resume(out_dir: str | Path, progress: bool = True, timesteps: int | None = None,
           command: str | None = None, device: str = "cpu") -> Path:
    """Resume the run in ``out_dir`` with its stored arguments (``run.json``, ``run.toml``).

    :param timesteps: a new total (default: the stored one).
    :param device: torch device (see :func:`train`).
    """
    stored = load_run(out_dir)
    spec = load_run_spec(Path(out_dir) / "run.toml")
    return train(stored["env_id"], stored["env_config"], spec, timesteps or stored["timesteps"],
                 stored["n_envs"], stored["seed"], out_dir, resume=True, progress=progress, command=command,
                 more_envs=[(i, c) for i, c in stored.get("more_envs", ())], device=device, init=stored.get("init"))


def last_evaluation(out_dir: str | Path) -> dict[str, Any] | None:
    """The last row of a run's ``evaluations.csv`` (:data:`EVAL_COLUMNS`, numbers; NaN as ``None``), or ``None``
    when the run has made no evaluation."""
    rows = read_evaluations_csv(Path(out_dir) / "evaluations.csv")
    if not rows:
        return None
    row: dict[str, Any] = {}
    for key, text in rows[-1].items():
        value = float(text)
        row[key] = None if math.isnan(value) else int(value) if value.is_integer() and key in _COUNTS else value
    return row


_COUNTS = ("timesteps", "episodes", "failed")

__all__ = ["ALGOS", "EVAL_COLUMNS", "RestartOnSimulationError", "greedy_episode", "last_evaluation", "latest_checkpoint",
           "load_run", "resume", "save_checkpoint", "train"]
