"""The environment follows its bank: a mixed bank's action space, observation and masks; SUMO's driver as a
member, taking the ego over and handing it back with its pose and speed continuous."""

from __future__ import annotations

import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from hctrl_sumo.envs.plans import PLAN_FEATURES
from tests.test_controllers import SHARED

MIXED = """
[[bank.member]]
name = "cilqr-defensive"
kind = "cilqr"
v_ref = 6.0
[bank.member.safety]
time_gap = 1.5

[[bank.member]]
name = "idm"
kind = "idm"
v_ref = 7.0

[[bank.member]]
name = "sumo"
kind = "sumo"
"""


@pytest.fixture
def mixed_bank(tmp_path: Path) -> Path:
    path = tmp_path / "mixed.toml"
    path.write_text(SHARED + textwrap.dedent(MIXED), encoding="utf-8")
    return path


def test_a_mixed_bank_sets_the_action_space_the_observation_and_the_masks(mixed_bank: Path) -> None:
    config = {"controllers": str(mixed_bank), "observation": {"controller": True, "plans": True},
              "action": {"mask": "failure"}}
    env = gym.make("hctrl/Intersection-v0", config=config)
    try:
        obs, info = env.reset(seed=1)
        assert env.action_space == gym.spaces.Discrete(3)
        plain = gym.make("hctrl/Intersection-v0").observation_space.shape[0]
        assert obs.shape == (plain + 3 + 3 * len(PLAN_FEATURES),)
        assert info["action_mask"].shape == (3,)
        names = []
        for action in (1, 2, 0):
            obs, _, terminated, truncated, info = env.step(action)
            names.append(info["controller_name"])
            assert obs[plain:plain + 3].tolist() == [float(k == action) for k in range(3)]
            if terminated or truncated:
                break
        assert names == ["idm", "sumo", "cilqr-defensive"][:len(names)] and len(names) >= 2
    finally:
        env.close()


def test_sumo_member_takes_the_ego_over_and_hands_it_back_continuously(mixed_bank: Path) -> None:
    env = gym.make("hctrl/Roundabout-v0", config={"controllers": str(mixed_bank), "reactive_followers": False})
    try:
        env.reset(seed=4)
        u = env.unwrapped
        vehicle, dt = u.bank.vehicle, 0.1
        rows, chosen = [np.r_[u.episode.ego]], []
        for action in (0, 2, 2, 0, 1, 2, 0, 2):
            _, _, terminated, truncated, info = env.step(action)
            sub = info["substeps"]
            rows += list(np.column_stack([sub["x"], sub["y"], sub["v"], sub["psi"]]))
            chosen += [action] * len(sub["t"])
            if terminated or truncated:
                break
    finally:
        env.close()
    poses, chosen = np.array(rows), np.array(chosen)
    assert {0, 2} <= set(chosen.tolist()) and (np.diff(chosen) != 0).sum() >= 3  # several hand-overs both ways
    # SUMO's driver moved the ego: its speed is not a planner's constant
    assert np.ptp(poses[1:][chosen == 2, 2]) > 0.05
    # no jump in pose or speed at any sub-step, hand-overs included: each within what the speed and limits allow
    travelled = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert (travelled <= dt * np.maximum(poses[:-1, 2], poses[1:, 2]) + 1e-6).all()
    assert (np.abs(np.diff(poses[:, 2])) <= dt * max(vehicle.accel_max, vehicle.brake_max) + 1e-9).all()
    turn = np.abs(np.angle(np.exp(1j * np.diff(poses[:, 3]))))
    assert (turn <= dt * poses[1:, 2] * np.tan(vehicle.steer_max) / vehicle.wheelbase + 1e-6).all()


BAD_BANK = """
[[bank.member]]
name = "mine"
class = "no_such_package.planners:Planner"
"""


@pytest.mark.parametrize("argv", [
    ["train", "--scenario", "intersection", "--timesteps", "8", "--out", "{out}"],
    ["evaluate", "--scenario", "intersection", "--policies", "cilqr:all", "--episodes", "1", "--out", "{out}"],
    ["sweep", "--scenario", "intersection", "--grid", "gamma=0.9", "--seeds", "0", "--timesteps", "8",
     "--out", "{out}"],
    ["demo", "--episodes", "1", "--out", "{out}"],
    ["plot", "episode", "--scenario", "intersection", "--policy", "fixed:0", "--out", "{out}/e.png"],
    ["plot", "speed", "--scenario", "intersection", "--policies", "fixed:0", "--out", "{out}/s.png"],
    ["render", "--scenario", "intersection", "--policy", "fixed:0", "--out", "{out}/e.gif"],
], ids=lambda argv: " ".join(argv[:2]))
def test_a_bank_that_does_not_load_is_one_line_on_every_command_and_nothing_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    from hctrl_sumo.cli import main

    bank = tmp_path / "bad.toml"
    bank.write_text(SHARED + textwrap.dedent(BAD_BANK), encoding="utf-8")
    out = tmp_path / "out"
    assert main([*(a.format(out=out) for a in argv), "--bank", str(bank)]) == 2
    captured = capsys.readouterr()
    line = captured.err.strip()
    assert "\n" not in line and str(bank) in line and "mine" in line and "no_such_package" in line, line
    assert not out.exists()


def test_a_figure_of_a_member_of_another_bank(mixed_bank: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from hctrl_sumo.cli import main

    out = tmp_path / "idm.png"
    assert main(["plot", "speed", "--scenario", "intersection", "--policies", "fixed:idm,fixed:cilqr-defensive",
                 "--duration", "3", "--bank", str(mixed_bank), "--out", str(out), "--no-progress", "--json"]) == 0
    assert out.stat().st_size > 10_000 and str(out) in capsys.readouterr().out
