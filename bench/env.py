"""Coordinator steps per second with random actions, beside highway-env's roundabout-v0 and intersection-v0.

Every coordinator step of ours counts its ten 0.1 s sub-steps: ten CILQR replans, ten SUMO steps, the replayed
traffic and the collision checks. highway-env's envs run with their own defaults (15 Hz simulation, 1 Hz policy).
Prints one JSON object on its last line; medians over ``--repeats`` timed runs of ``--steps`` steps each.
``member_call_us`` is what a member's call from the env costs beyond the member's own work (the bank's dispatch,
the warm start, the check of a user's answer), per call, for the bundled bank, ``controllers/mixed.toml`` and the
example package's bank (its ``GapKeeper`` taken by class path, so through the checks of a user's class).
``--plans`` also times ours with ``[observation] plans = true`` (every controller plans at every coordinator
step) and reports what that costs per coordinator step, the members split over ``plan_threads`` threads side by
side (:mod:`hctrl_sumo.planning.threads`; default one per CPU, ``--plan-threads 1`` for one after the other).

``substep_ms`` breaks one sub-step down (from one more run of ``--steps`` steps, timed per part; the rates above
are measured without that timing): ``planning`` (the controller's replan), ``sumo`` (showing SUMO the ego and
SUMO's step), ``replay`` (the recorded traffic into SUMO, followers handed to SUMO's drivers), ``observation``
(reading the other vehicles each sub-step, and the coordinator's observation each step), ``checks`` (collision,
time to collision, progress) and ``other`` (the rest of the env's step: reward, info, the highway-env road).

    python bench/env.py --json [--scenario roundabout] [--dataset-dir D] [--steps 200] [--repeats 3]
                           [--plans [--plan-threads N]]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import hctrl_sumo  # noqa: F401  (first: it holds numpy's SIMD level, as the hctrl command does)
import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's ids)
import numpy as np

import hctrl_sumo.envs  # noqa: F401
from hctrl_sumo.envs.driver import BankDriver, SumoDriver
from hctrl_sumo.envs.episode import EpisodeState
from hctrl_sumo.envs.observation import CoordinatorObservation
from hctrl_sumo.envs.traffic import TrafficAroundEgo
from hctrl_sumo.fileio import json_text
from hctrl_sumo.planning.bank import ControllerBank
from hctrl_sumo.planning.threads import plan_threads, set_plan_threads
from hctrl_sumo.sim.session import SumoSession

PARTS = {
    "planning": [(ControllerBank, "act")],
    "sumo": [(BankDriver, "sync"), (SumoDriver, "sync"), (SumoSession, "step")],
    "replay": [(TrafficAroundEgo, "apply"), (TrafficAroundEgo, "hand_off_followers")],
    "observation": [(TrafficAroundEgo, "observe"), (CoordinatorObservation, "observe")],
    "checks": [(EpisodeState, "check")],
}
"""Each part: the methods whose wall time it sums. None of them calls another of the list, so nothing counts twice."""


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


@contextlib.contextmanager
def timed_parts(totals: dict[str, float]) -> Iterator[None]:
    """Add the wall time spent in each part's methods to ``totals`` while the block runs."""
    originals = []

    def wrap(part: str, method):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                totals[part] += time.perf_counter() - t0
        return timed

    for part, targets in PARTS.items():
        for owner, name in targets:
            method = owner.__dict__[name]
            originals.append((owner, name, method))
            setattr(owner, name, wrap(part, method))
    try:
        yield
    finally:
        for owner, name, method in originals:
            setattr(owner, name, method)


def substep_breakdown(env: gym.Env, steps: int) -> dict[str, float]:
    """Milliseconds per 0.1 s sub-step in each part, over ``steps`` coordinator steps of random actions."""
    totals = dict.fromkeys(PARTS, 0.0)
    substeps = 0
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episode = 0
    with timed_parts(totals):
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            substeps += len(info["substeps"]["t"])
            if terminated or truncated:
                episode += 1
                env.reset(seed=episode)
        wall = time.perf_counter() - t0
    # resets (a new SUMO each episode) are part of the rate too: they fall into "other"
    out = {part: 1e3 * t / max(substeps, 1) for part, t in totals.items()}
    out["other"] = 1e3 * wall / max(substeps, 1) - sum(out.values())
    return {k: round(v, 4) for k, v in out.items()}


REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "hctrl-example-controller"


def example_bank(folder: Path) -> Path:
    """The example package's bank with its controller taken by class path (no install needed)."""
    if str(EXAMPLE / "src") not in sys.path:
        sys.path.insert(0, str(EXAMPLE / "src"))
    text = (EXAMPLE / "bank.toml").read_text().replace('kind = "gap-keeper"', 'class = "hctrl_example_controller:GapKeeper"')
    path = folder / "example-bank.toml"
    path.write_text(text)
    return path


def member_call_us(env_id: str, config: dict, bank: str, steps: int) -> float:
    """Microseconds per member call spent in the bank around the member's own ``act`` (median of 3 runs)."""
    env = gym.make(env_id, config={**config, "controllers": bank}).unwrapped
    runs = []
    try:
        steps_per_s(env, max(steps // 10, 5), seed=999)  # warm-up
        for k in range(3):
            own, around, calls = [0.0], [0.0], [0]
            members = env.bank._controllers
            originals = [m.act for m in members]

            def timed_member(act):
                def call(*args, **kwargs):
                    t0 = time.perf_counter()
                    try:
                        return act(*args, **kwargs)
                    finally:
                        own[0] += time.perf_counter() - t0
                return call

            bank_plan = env.bank.plan

            def timed_plan(*args, **kwargs):
                t0 = time.perf_counter()
                try:
                    return bank_plan(*args, **kwargs)
                finally:
                    around[0] += time.perf_counter() - t0
                    calls[0] += 1

            for m, act in zip(members, originals):
                m.act = timed_member(act)
            env.bank.plan = timed_plan
            try:
                steps_per_s(env, steps, seed=k)
            finally:
                for m, act in zip(members, originals):
                    m.act = act
                del env.bank.plan
            # the two timers' own cost (two perf_counter pairs and a call) counts against the bank: an upper bound
            runs.append(1e6 * (around[0] - own[0]) / max(calls[0], 1))
    finally:
        env.close()
    return statistics.median(runs)


def _positive(text: str) -> int:
    value = int(text) if text.strip().isdigit() else 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="roundabout")
    parser.add_argument("--dataset-dir", default=None)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--plans", action="store_true", help="also time the observation with every plan's features")
    parser.add_argument("--plan-threads", type=_positive, default=None,
                        help="threads the bank's members plan on with --plans (default: one per CPU)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    env_id = "hctrl/INTERACTION-v0" if args.dataset_dir else f"hctrl/{args.scenario.capitalize()}-v0"
    config = {"scenario": args.scenario, "dataset_dir": args.dataset_dir} if args.dataset_dir else {}
    ours = gym.make(env_id, config=config).unwrapped
    rate = median_rate(ours, args.steps, args.repeats)
    breakdown = substep_breakdown(ours, args.steps)
    ours.close()
    plans_rate = None
    if args.plans:
        set_plan_threads(args.plan_threads)
        ours = gym.make(env_id, config={**config, "observation": {"plans": True}}).unwrapped
        plans_rate = median_rate(ours, args.steps, args.repeats)
        ours.close()
    with tempfile.TemporaryDirectory() as tmp:
        overhead = {name: round(member_call_us(env_id, config, bank, args.steps), 2) for name, bank in
                    (("cilqr9", "cilqr9"), ("mixed", str(REPO / "controllers" / "mixed.toml")),
                     ("example", str(example_bank(Path(tmp)))))}
    anchors = {}
    for name in ("intersection-v0", "roundabout-v0"):
        env = gym.make(name).unwrapped
        anchors[name] = median_rate(env, args.steps, args.repeats)
        env.close()
    result = {
        "env": env_id if not args.dataset_dir else f"{env_id}:{args.scenario}",
        "coordinator_steps_per_s": round(rate, 2),
        "substeps_per_coordinator_step": 10,
        "substep_ms": breakdown,
        "member_call_us": overhead,
        "highway_env_intersection_steps_per_s": round(anchors["intersection-v0"], 2),
        "highway_env_roundabout_steps_per_s": round(anchors["roundabout-v0"], 2),
        "ratio_vs_intersection": round(rate / anchors["intersection-v0"], 3),
        "ratio_vs_roundabout": round(rate / anchors["roundabout-v0"], 3),
        **({} if plans_rate is None else {
            "plans_coordinator_steps_per_s": round(plans_rate, 2),
            "plans_ms_per_coordinator_step": round(1000.0 / plans_rate - 1000.0 / rate, 1),
            "plans_time_ratio": round(rate / plans_rate, 3),
            "plan_threads": plan_threads()}),
        "steps": args.steps,
        "repeats": args.repeats,
    }
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
