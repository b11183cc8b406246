"""Many consecutive episodes in one process: memory growth and every error, on the bundled roundabout.

Random controller switching, each episode reset with its own seed. Memory is the process's resident set size
(RSS), read after episode ``--warmup`` (numba compiled, caches filled) and at the end; growth is reported in
percent of the first reading. Prints one JSON object on its last line.

    python bench/long_run.py --json [--episodes 1000] [--warmup 50] [--scenario roundabout]
"""

from __future__ import annotations

import argparse
import collections
import resource
import time
import warnings

import gymnasium as gym
import numpy as np

import hctrl_sumo.envs  # noqa: F401
from hctrl_sumo.fileio import json_text


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--scenario", default="roundabout")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    env = gym.make(f"hctrl/{args.scenario.capitalize()}-v0").unwrapped
    rng = np.random.default_rng(0)
    reasons: collections.Counter[str] = collections.Counter()
    errors: list[str] = []
    base = None
    steps = 0
    t0 = time.perf_counter()
    for episode in range(args.episodes):
        if episode == args.warmup:
            base = rss_mb()
        try:
            env.reset(seed=episode)
            while True:
                _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
                steps += 1
                if terminated or truncated:
                    break
            reasons[(info["end"] or "completed").split(":")[0]] += 1
        except Exception as exc:  # every error is counted and named: the point of the run
            errors.append(f"episode {episode}: {type(exc).__name__}: {exc}")
    end = rss_mb()
    env.close()
    result = {
        "episodes": args.episodes,
        "steps": steps,
        "wall_s": round(time.perf_counter() - t0, 1),
        "rss_mb_after_warmup": round(base, 1) if base else None,
        "rss_mb_end": round(end, 1),
        "rss_growth_pct": round(100.0 * (end - base) / base, 2) if base else None,
        "errors": len(errors),
        "first_errors": errors[:5],
        "end_reasons": dict(reasons),
    }
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
