"""The example package of examples/: installed with pip, its controller is found by its entry point and drives
in a bank through ``hctrl train`` and ``hctrl evaluate``; a model is refused in an env with another bank; a bank's
members are evaluated alone by name."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from hctrl_sumo.agents.policies import BankIndex, make_policies
from hctrl_sumo.errors import PolicyError
from hctrl_sumo.paths import ROOT
from tests.strategies import assert_one_line

EXAMPLE = ROOT / "examples" / "hctrl-example-controller"
BANK = EXAMPLE / "bank.toml"


@pytest.fixture(scope="module")
def installed() -> None:
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--no-deps", "--no-build-isolation", "--no-index", str(EXAMPLE)], check=True)
    yield
    subprocess.run([*pip, "uninstall", "-y", "hctrl-example-controller"], check=True)


def hctrl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hctrl_sumo.cli", *args], capture_output=True, text=True,
                          timeout=1500)


def test_the_installed_example_trains_and_evaluates_in_a_bank(installed: None, tmp_path: Path) -> None:
    from hctrl_sumo.planning.bank import load_bank
    from hctrl_sumo.planning.controller import installed_controllers

    assert installed_controllers()["gap-keeper"] == "hctrl_example_controller:GapKeeper"
    bank = load_bank(BANK)
    assert bank.names == ["cilqr:3", "cilqr:7-defensive", "idm", "gap-keeper"]
    assert type(bank[3]).__name__ == "GapKeeper" and bank[3].time_gap == 2.0

    run = tmp_path / "run"
    spec = tmp_path / "run.toml"
    spec.write_text("[run]\nlearning_starts = 4\nbatch_size = 4\ntrain_freq = 2\nbuffer_size = 100\n"
                    "eval_every = 0\ncheckpoint_every = 100\n", encoding="utf-8")
    done = hctrl("train", "--scenario", "intersection", "--bank", str(BANK), "--spec", str(spec), "--timesteps", "8",
                 "--out", str(run), "--no-progress")
    assert done.returncode == 0, done.stderr
    out = tmp_path / "eval"
    done = hctrl("evaluate", "--scenario", "intersection", "--bank", str(BANK), "--episodes", "2", "--out", str(out),
                 "--policies", f"hctrl:{run / 'model.zip'},fixed:gap-keeper,fixed:idm", "--no-progress", "--json")
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    rows = results["policies"]
    assert set(rows) == {"fixed:gap-keeper", "fixed:idm", f"hctrl:{run / 'model.zip'}"}
    assert all(row["episodes"] == 2 and row["failed"] == 0 for row in rows.values())
    # the model recorded its bank: in the paper's bank it is refused, both banks named
    refused = hctrl("evaluate", "--scenario", "intersection", "--episodes", "1", "--out", str(tmp_path / "other"),
                    "--policies", f"hctrl:{run / 'model.zip'}", "--no-progress")
    assert refused.returncode == 2
    line = refused.stderr.strip()
    assert "\n" not in line and "trained with the bank cilqr:3, cilqr:7-defensive, idm, gap-keeper" in line
    assert "the environment has cilqr:0, cilqr:2" in line
    assert not (tmp_path / "other" / "results.json").exists()


def test_members_are_evaluated_alone_by_name_or_position_and_cilqr_all_names_each() -> None:
    index = BankIndex({3.0: 0, 7.0: 1, "cilqr:3": 0, "cilqr:7-defensive": 1, "idm": 2, "gap-keeper": 3})
    space = gym.spaces.Discrete(4)
    policies = make_policies("fixed:idm,fixed:3,cilqr:7,cilqr:all", space, space, index)
    assert {n: p.action for n, p in policies.items()} == {
        "fixed:idm": 2, "fixed:3": 3, "cilqr:7": 1, "fixed:cilqr:3": 0, "fixed:cilqr:7-defensive": 1,
        "fixed:gap-keeper": 3}
    with pytest.raises(PolicyError) as info:
        make_policies("fixed:mpc", space, space, index)
    assert_one_line(info.value, "fixed:mpc", "no member 'mpc'", "cilqr:3, cilqr:7-defensive, idm, gap-keeper")
    # the paper's bank keeps its names
    nine = BankIndex({**{float(v): k for k, v in enumerate((0, 2, 3))}, **{f"cilqr:{v}": k for k, v in
                                                                          enumerate((0, 2, 3))}})
    assert list(make_policies("cilqr:all", gym.spaces.Discrete(3), gym.spaces.Discrete(3), nine)) == [
        "cilqr:0", "cilqr:2", "cilqr:3"]
