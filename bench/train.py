"""What bounds training: steps/s of the environment alone, of learning alone, and of the whole training.

- ``env``: coordinator steps per second of the training env with random actions (as ``bench/env.py``).
- ``learning``: Double-DQN gradient steps per second on a full replay buffer (the run spec's network, batch size
  and n-step returns; one torch thread, as ``hctrl train`` uses), and the env steps per second that this
  allows at the spec's ``gradient_steps / train_freq``.
- ``training``: ``hctrl train``'s own loop (``hctrl_sumo.agents.train.train``) for a short run, timed for
  ``--steps`` and for twice that; their difference removes the fixed start-up cost. Evaluations are off and
  learning starts after ``--learning-starts`` steps, so that the short run spends its steps learning.

The projection of the run spec's ``--project`` steps adds the evaluations the run spec makes
(``eval_episodes`` every ``eval_every`` steps, episodes as long as the shipped model's last evaluations) at the
env's rate. Prints one JSON object on its last line.

    python bench/train.py --json [--scenario roundabout] [--spec models/run.toml] [--steps 400] [--repeats 3]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.logger import configure

import hctrl_sumo  # noqa: F401  (registers the ids)
from hctrl_sumo.agents.ddqn import DuelingDQNPolicy
from hctrl_sumo.agents.env_factory import env_config_for, env_id_for
from hctrl_sumo.agents.runspec import load_run_spec
from hctrl_sumo.agents.train import ALGOS, _algo_kwargs, train
from hctrl_sumo.fileio import json_text

sys.path.insert(0, str(Path(__file__).parent))
from env import median_rate  # noqa: E402  (bench/env.py: the env's own rate, measured the same way)

ROOT = Path(__file__).resolve().parent.parent


def learning_rate(env: gym.Env, spec, gradient_steps: int, repeats: int) -> float:
    """Gradient steps per second of the run spec's model on a full buffer of the env's spaces."""
    torch.set_num_threads(1)
    policy = DuelingDQNPolicy if spec.dueling else "MlpPolicy"
    model = ALGOS[spec.algo](policy, env, seed=0, device="cpu", **_algo_kwargs(spec))
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    space = env.observation_space
    buf = model.replay_buffer
    for _ in range(buf.buffer_size):
        obs, nxt = space.sample(), space.sample()
        buf.add(obs[None], nxt[None], np.array([[rng.integers(env.action_space.n)]]), np.array([rng.normal()]),
                np.array([rng.random() < 0.03]), [{}])
    model.train(gradient_steps=10, batch_size=spec.batch_size)  # warm-up
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.train(gradient_steps=gradient_steps, batch_size=spec.batch_size)
        rates.append(gradient_steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def training_rate(env_id: str, config: dict, spec, steps: int, learning_starts: int) -> tuple[float, float]:
    """Marginal env steps per second of ``train`` between a run of ``steps`` and one of ``2 * steps``; and the
    fixed start-up cost (s) that the difference removes."""
    short = dataclasses.replace(spec, eval_every=0, learning_starts=learning_starts, checkpoint_every=10 ** 9)
    walls = []
    for n in (steps, 2 * steps):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            train(env_id, config, short, n, 1, 0, Path(out) / "run", progress=False, command="bench/train.py")
            walls.append(time.perf_counter() - t0)
    per_step = (walls[1] - walls[0]) / steps
    return 1.0 / per_step, walls[0] - steps * per_step


def eval_steps(scenario: str, spec, project: int) -> float:
    """Env steps of the evaluations a ``project``-step run makes, episodes as long as the shipped model's."""
    if spec.eval_every <= 0:
        return 0.0
    path = ROOT / "models" / scenario / "evaluations.csv"
    lengths = [float(r["mean_length"]) for r in csv.DictReader(path.open())] if path.is_file() else [50.0]
    return (project // spec.eval_every) * spec.eval_episodes * statistics.median(lengths[-3:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="roundabout")
    parser.add_argument("--dataset-dir", default=None)
    parser.add_argument("--spec", default=str(ROOT / "models" / "run.toml"))
    parser.add_argument("--steps", type=int, default=400, help="steps of the short training run (and twice that)")
    parser.add_argument("--learning-starts", type=int, default=100)
    parser.add_argument("--env-steps", type=int, default=200, help="steps of each timed env run")
    parser.add_argument("--gradient-steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--project", type=int, default=70000, help="training steps to project the wall time of")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    spec = load_run_spec(args.spec)
    env_id = env_id_for(args.scenario, args.dataset_dir)
    config = env_config_for(args.scenario, args.dataset_dir)
    env = gym.make(env_id, config=config)
    env_rate = median_rate(env.unwrapped, args.env_steps, args.repeats)
    grad_rate = learning_rate(env, spec, args.gradient_steps, args.repeats)
    env.close()
    learn_env_rate = grad_rate * spec.train_freq / spec.gradient_steps
    train_rate, startup = training_rate(env_id, config, spec, args.steps, args.learning_starts)
    evals = eval_steps(args.scenario, spec, args.project)
    projected = args.project / train_rate + evals / env_rate
    result = {
        "env": env_id if not args.dataset_dir else f"{env_id}:{args.scenario}",
        "spec": args.spec,
        "env_steps_per_s": round(env_rate, 2),
        "gradient_steps_per_s": round(grad_rate, 1),
        "learning_env_steps_per_s": round(learn_env_rate, 1),
        "training_steps_per_s": round(train_rate, 2),
        "training_startup_s": round(startup, 1),
        "bound_by": "env" if env_rate < learn_env_rate else "learning",
        "projected_steps": args.project,
        "projected_eval_env_steps": int(evals),
        "projected_wall_min": round(projected / 60.0, 1),
        "steps": args.steps,
        "repeats": args.repeats,
    }
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
