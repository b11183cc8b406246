"""Today's code against outputs recorded from the bundled scenarios: evaluation files byte for byte, and the
ego's per-step trajectory, rewards and end reasons within 1e-9.

The recorded outputs are in ``tests/data/reference/``; ``python tests/test_reference.py`` records them again
(only where a change of results is intended, and said so in its commit).
"""

from __future__ import annotations

import numpy_level

numpy_level.pin()  # before numpy loads: the data are compared exactly (see numpy_level)

import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hctrl_sumo.agents.env_factory import controller_v_refs, env_id_for, make_env
from hctrl_sumo.agents.policies import make_policy
from hctrl_sumo.cli import main
from hctrl_sumo.eval.rollout import episode_config, rollout

REPO = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data" / "reference"
DURATION = 8.0
"""Simulated seconds of every reference episode (short, so the test stays quick)."""

EVALUATIONS = {
    "roundabout-replay": ["--scenario", "roundabout", "--policies",
                          "hctrl:models/roundabout/model.zip,cilqr:3,random,sumo", "--episodes", "2", "--seed", "3"],
    "intersection-reactive": ["--scenario", "intersection", "--agents", "reactive", "--policies",
                              "hctrl:models/intersection/model.zip,cilqr:9,random,sumo", "--episodes", "2",
                              "--seed", "7"],
}
"""Name -> ``hctrl evaluate`` options (run from the repository root, ``--env-config`` with ``duration``)."""

TRAJECTORIES = {
    "roundabout-replay": ("roundabout", {}, (0, 1)),
    "roundabout-sumo-driver": ("roundabout", {"ego_driver": "sumo"}, (4,)),
    "intersection-reactive": ("intersection", {"agents": "reactive"}, (2,)),
    "intersection-replay": ("intersection", {}, (5,)),
}
"""Name -> scenario, env config, seeds; each episode's actions are drawn from ``default_rng(seed)``."""

ENDINGS = {
    "roundabout-sumo-collision": ("roundabout", "sumo", 2, {"duration": 20.0}, "collision"),
    # a start turned towards the road's edge (heading noise 0.6 rad): CILQR#9 cannot keep off it
    "roundabout-cilqr9-failure": ("roundabout", "cilqr:9", 4, {"duration": 8.0, "ego_noise": {"heading_std": 0.6}},
                                  "controller failure: infeasible: road edge at first step"),
    "intersection-cilqr9-completed": ("intersection", "cilqr:9", 0, {"duration": 20.0}, "completed"),
}
"""Name -> scenario, policy, test-split seed, env config, and how the episode ends: one episode for each way an
episode ends before its time limit (the evaluations and trajectories above all reach it)."""

SUBSTEPS = ("t", "x", "y", "v", "psi", "accel", "steer", "ttc")


def run_evaluation(name: str, out: Path) -> dict[str, bytes]:
    """Run evaluation ``name`` into ``out``; its files (results and journals) by path relative to ``out``."""
    config = out.parent / f"{name}.toml"
    config.write_text(f"duration = {DURATION}\n")
    assert main(["evaluate", *EVALUATIONS[name], "--out", str(out), "--env-config", str(config), "--jobs", "2",
                 "--no-progress"]) == 0
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _finite(values: Any) -> list[Any]:
    return [v if math.isfinite(v) else str(v) for v in np.asarray(values, dtype=float).tolist()]


def run_trajectory(scenario: str, config: dict[str, Any], seed: int) -> dict[str, Any]:
    """One episode of random controller choices: per step the sub-steps, reward terms, observation and end."""
    env = make_env(env_id_for(scenario, None), {**config, "duration": DURATION})
    try:
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        steps = [{"obs": _finite(obs), "ego": _finite(info["ego"])}]
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            done = terminated or truncated
            steps.append({
                "obs": _finite(obs), "ego": _finite(info["ego"]), "reward": float(reward),
                "rewards": {k: float(v) for k, v in info["rewards"].items()},
                "substeps": {k: _finite(info["substeps"][k]) for k in SUBSTEPS},
                "terminated": bool(terminated), "truncated": bool(truncated), "end": info["end"],
                "controller": info["controller_name"], "progress": float(info["progress"]),
            })
        return {"recording": info["recording"], "start_frame": info["start_frame"], "task": info["task"],
                "route": info["route"], "steps": steps}
    finally:
        env.close()


def run_ending(scenario: str, policy: str, seed: int, config: dict[str, Any]) -> dict[str, Any]:
    """One test-split episode of ``policy``, as evaluation runs it: its end (and SB3's ``is_success``), metrics,
    rewards and sub-steps."""
    env_id, base = episode_config(scenario)
    env = make_env(env_id, {**base, **config})
    try:
        index = {v: i for i, v in enumerate(controller_v_refs(env))}
        made = make_policy(policy, env.observation_space, env.action_space, index)
        if made.env_config:  # the sumo ego: SUMO's driver drives
            env.close()
            env = make_env(env_id, {**base, **config, **made.env_config})
        episode = rollout(env, made, seed, policy)
    finally:
        env.close()
    metrics = {k: (_finite([v])[0] if isinstance(v, float) else v) for k, v in asdict(episode.metrics(0)).items()}
    return {"end": episode.outcome, "is_success": bool(episode.infos[-1]["is_success"]), "metrics": metrics,
            "rewards": _finite(episode.rewards), "controllers": episode.controllers.tolist(),
            "ego": [_finite(e) for e in episode.ego], "substeps": {k: _finite(v) for k, v in episode.substeps.items()}}


def _close(got: Any, want: Any, where: str) -> None:
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for k in want:
            _close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), f"{where}: {len(got)} values, recorded {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            _close(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=0, abs=1e-9), where
    else:
        assert got == want, where


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EVALUATIONS))
def test_evaluation_files_are_byte_identical_to_the_recorded_ones(name, tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    got = run_evaluation(name, tmp_path / "out")
    want = {str(p.relative_to(DATA / name)): p.read_bytes() for p in sorted((DATA / name).rglob("*")) if p.is_file()}
    assert sorted(got) == sorted(want)
    for path, data in want.items():
        assert got[path] == data, f"{name}/{path} differs from the recorded file"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_trajectories_match_the_recorded_ones(name):
    scenario, config, seeds = TRAJECTORIES[name]
    want = json.loads((DATA / f"{name}.json").read_text())
    for seed in seeds:
        _close(run_trajectory(scenario, config, seed), want[str(seed)], f"{name} seed {seed}")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ENDINGS))
def test_episodes_ending_early_match_the_recorded_ones(name):
    scenario, policy, seed, duration, end = ENDINGS[name]
    want = json.loads((DATA / "endings.json").read_text())[name]
    assert want["end"] == end, f"{name}: recorded as {want['end']}"
    got = run_ending(scenario, policy, seed, duration)
    assert got["end"] == end
    assert got["is_success"] == (end == "completed")  # what SB3's success_rate counts
    _close(got, want, name)


def record() -> None:
    """Record every reference output into ``tests/data/reference/`` (run from anywhere)."""
    import os
    import shutil
    import tempfile

    os.chdir(REPO)
    DATA.mkdir(parents=True, exist_ok=True)
    for name in EVALUATIONS:
        shutil.rmtree(DATA / name, ignore_errors=True)
        with tempfile.TemporaryDirectory() as tmp:
            for path, data in run_evaluation(name, Path(tmp) / "out").items():
                (DATA / name / path).parent.mkdir(parents=True, exist_ok=True)
                (DATA / name / path).write_bytes(data)
    for name, (scenario, config, seeds) in TRAJECTORIES.items():
        out = {str(seed): run_trajectory(scenario, config, seed) for seed in seeds}
        (DATA / f"{name}.json").write_text(json.dumps(out, indent=None, separators=(",", ":")) + "\n")
    endings = {name: run_ending(*case[:4]) for name, case in ENDINGS.items()}
    (DATA / "endings.json").write_text(json.dumps(endings, indent=None, separators=(",", ":")) + "\n")


if __name__ == "__main__":
    sys.exit(record())
