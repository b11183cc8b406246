"""SUMO's ``--seed`` comes from the episode's seed: SUMO-driven traffic (reactive drivers, the ``sumo`` ego) draws
other randomness in each episode, and the same seed gives the same episode."""

from __future__ import annotations

import numpy as np

from hctrl_sumo.envs.coordinator import CoordinatorEnv

REACTIVE = {"scenario": "roundabout", "agents": "reactive", "duration": 4.0}


def sumo_seed_of(env: CoordinatorEnv) -> int:
    cmd = env.unwrapped._world.session.command()
    return int(cmd[cmd.index("--seed") + 1])


def traffic(env: CoordinatorEnv, seed: int, steps: int = 4) -> tuple[int, list[tuple[list[str], np.ndarray]]]:
    """SUMO's seed of the episode and the other vehicles (ids, poses) after each step under CILQR#5."""
    env.reset(seed=seed)
    used = sumo_seed_of(env)
    seen = []
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(5)
        seen.append((list(env.episode.others_ids), env.episode.others.copy()))
        if terminated or truncated:
            break
    return used, seen


def test_each_episode_seed_gives_sumo_its_own_seed_and_the_same_one_again():
    env = CoordinatorEnv({**REACTIVE})
    seeds = {}
    for seed in (0, 1, 2, 3, 4, 5):
        env.reset(seed=seed)
        seeds[seed] = sumo_seed_of(env)
    env.reset(seed=3)
    again = sumo_seed_of(env)
    env.close()
    assert len(set(seeds.values())) == len(seeds), seeds
    assert again == seeds[3]


def test_sumo_seed_shifts_every_episodes_seed():
    a, b = CoordinatorEnv({**REACTIVE}), CoordinatorEnv({**REACTIVE, "sumo_seed": 1})
    a.reset(seed=4)
    b.reset(seed=4)
    assert sumo_seed_of(b) == (sumo_seed_of(a) + 1) % 2**31
    a.close()
    b.close()


def test_sumo_driven_traffic_differs_with_sumo_seed_and_repeats_with_the_episode_seed():
    # the same episode seed gives the same start; sumo_seed moves only SUMO's seed, and SUMO's drivers
    # (Krauss, imperfection sigma 0.5) then drive otherwise
    env = CoordinatorEnv({**REACTIVE})
    seed_a, first = traffic(env, seed=2)
    seed_again, again = traffic(env, seed=2)
    env.close()
    shifted_env = CoordinatorEnv({**REACTIVE, "sumo_seed": 12345})
    seed_b, shifted = traffic(shifted_env, seed=2)
    shifted_env.close()
    assert seed_again == seed_a != seed_b
    assert len(first) == len(again) and all(ia == ib and np.array_equal(pa, pb)
                                            for (ia, pa), (ib, pb) in zip(first, again))
    assert first[0][1].shape[0] > 0, "no reactive traffic to compare"
    assert any(ia != ib or not np.array_equal(pa, pb) for (ia, pa), (ib, pb) in zip(first, shifted))
