"""Coordinator steps per second with random actions, beside highway-env's roundabout-v0 and intersection-v0.

Every coordinator step of ours counts its ten 0.1 s sub-steps: ten CILQR replans, ten SUMO steps, the replayed
traffic and the collision checks. highway-env's envs run with their own defaults (15 Hz simulation, 1 Hz policy).
Prints one JSON object on its last line; medians over ``--repeats`` timed runs of ``--steps`` steps each.

    python bench/env.py --json [--scenario roundabout] [--dataset-dir D] [--steps 200] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np

import hctrl_sumo.envs  # noqa: F401
from hctrl_sumo.fileio import json_text


def steps_per_s(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    episode = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        action = int(rng.integers(env.action_space.n))
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    return steps / (time.perf_counter() - t0)


def median_rate(env: gym.Env, steps: int, repeats: int) -> float:
    steps_per_s(env, max(steps // 10, 5), seed=999)  # warm-up: numba compilation, caches
    return statistics.median(steps_per_s(env, steps, seed=k) for k in range(repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="roundabout")
    parser.add_argument("--dataset-dir", default=None)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    env_id = "hctrl/INTERACTION-v0" if args.dataset_dir else f"hctrl/{args.scenario.capitalize()}-v0"
    config = {"scenario": args.scenario, "dataset_dir": args.dataset_dir} if args.dataset_dir else {}
    ours = gym.make(env_id, config=config).unwrapped
    rate = median_rate(ours, args.steps, args.repeats)
    ours.close()
    anchors = {}
    for name in ("intersection-v0", "roundabout-v0"):
        env = gym.make(name).unwrapped
        anchors[name] = median_rate(env, args.steps, args.repeats)
        env.close()
    result = {
        "env": env_id if not args.dataset_dir else f"{env_id}:{args.scenario}",
        "coordinator_steps_per_s": round(rate, 2),
        "substeps_per_coordinator_step": 10,
        "highway_env_intersection_steps_per_s": round(anchors["intersection-v0"], 2),
        "highway_env_roundabout_steps_per_s": round(anchors["roundabout-v0"], 2),
        "ratio_vs_intersection": round(rate / anchors["intersection-v0"], 3),
        "ratio_vs_roundabout": round(rate / anchors["roundabout-v0"], 3),
        "steps": args.steps,
        "repeats": args.repeats,
    }
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
