"""Reference episodes of the bundled scenarios: what the ego did and saw, step by step, for fixed seeds and a
fixed sequence of controller choices. ``tests/data/reference_episodes.npz`` holds them as recorded;
``test_reference_episodes.py`` replays the same episodes and compares.

    python tests/reference_episodes.py      # rewrite tests/data/reference_episodes.npz (only when a change of
                                            # behaviour is intended: the file is the behaviour being kept)
"""

from __future__ import annotations

import numpy_level

numpy_level.pin()  # before numpy loads: the data are compared exactly (see numpy_level)

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

import hctrl_sumo.envs  # noqa: F401  (registers the ids)

DATA = Path(__file__).parent / "data" / "reference_episodes.npz"
CASES = [(scenario, agents, seed) for scenario in ("Roundabout", "Intersection") for agents in ("replay", "reactive")
         for seed in (0, 1, 2)]
DURATION_S = 15.0
MAX_OBSTACLES = 8


def actions(seed: int, n: int) -> list[int]:
    """The fixed controller sequence of episode ``seed``: every controller, slow and fast, in a varied order."""
    return [(seed + 4 * k) % 9 for k in range(n)]


def case_key(scenario: str, agents: str, seed: int) -> str:
    return f"{scenario}-{agents}-{seed}"


def make(scenario: str, agents: str) -> gym.Env:
    """The bundled env of ``scenario`` with ``agents`` traffic and the reference episodes' duration."""
    warnings.simplefilter("ignore")
    return gym.make(f"hctrl/{scenario}-v0", config={"agents": agents, "duration": DURATION_S}).unwrapped


def record(env: gym.Env, seed: int) -> dict[str, np.ndarray]:
    """One episode's trace: per coordinator step the observation, reward and end flags; per 0.1 s sub-step the
    ego's state and control and its time-to-collision, and the obstacles its controller was given."""
    seen: list[np.ndarray] = []
    egos: list[np.ndarray] = []
    bank = env.bank

    def watching(index, scene):
        obstacles = np.full((MAX_OBSTACLES, 6), np.nan)
        obstacles[: len(scene.obstacles)] = scene.obstacles
        seen.append(obstacles)
        egos.append(scene.ego.copy())
        return type(bank).act(bank, index, scene)

    bank.act = watching
    try:
        obs, _ = env.reset(seed=seed)
        observations, rewards, ends, substeps = [obs], [], [], []
        for a in actions(seed, 1000):
            obs, reward, terminated, truncated, info = env.step(a)
            observations.append(obs)
            rewards.append(reward)
            ends.append((terminated, truncated))
            substeps.append(np.column_stack([info["substeps"][k] for k in ("x", "y", "v", "psi", "accel", "steer",
                                                                           "ttc")]))
            if terminated or truncated:
                break
    finally:
        del bank.act
    return {"obs": np.array(observations), "reward": np.array(rewards), "ends": np.array(ends),
            "substeps": np.vstack(substeps), "scene_ego": np.array(egos), "scene_obstacles": np.array(seen)}


def main() -> None:
    out: dict[str, np.ndarray] = {}
    envs: dict[tuple[str, str], gym.Env] = {}
    for scenario, agents, seed in CASES:
        env = envs.get((scenario, agents)) or envs.setdefault((scenario, agents), make(scenario, agents))
        for name, value in record(env, seed).items():
            out[f"{case_key(scenario, agents, seed)}/{name}"] = value
    for env in envs.values():
        env.close()
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **out)
    print(f"{DATA}: {len(CASES)} episodes, {DATA.stat().st_size} bytes")


if __name__ == "__main__":
    main()
