"""End to end on the bundled roundabout, through the CLI: train, resume, evaluate every kind of policy."""

from __future__ import annotations

import json

import pytest

from hctrl_sumo.cli import main

SMALL_RUN = """[run]
hidden_layers = [32, 32]
learning_starts = 50
buffer_size = 1000
batch_size = 16
target_update_interval = 50
checkpoint_every = 50
eval_every = 0
"""


ENV_CONFIG = "duration = 8.0\n\n[observation]\ncontroller = true\nroute_frame = true\ntime = true\n"
"""Ego features in the observation (the model says so), and 8 s episodes (the evaluation's journals say so)."""


def test_train_resume_evaluate_on_the_bundled_roundabout(tmp_path, capsys):
    """Train with --env-config, resume (the run keeps it), evaluate every kind of policy with it; the model without
    it is refused, and so is resuming its journals without it."""
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL_RUN)
    env_config = tmp_path / "env.toml"
    env_config.write_text(ENV_CONFIG)
    run = tmp_path / "run"
    assert main(["train", "--scenario", "roundabout", "--spec", str(spec), "--env-config", str(env_config),
                 "--timesteps", "100", "--seed", "1", "--out", str(run), "--no-progress"]) == 0
    for name in ("model.zip", "run.toml", "command.txt"):
        assert (run / name).is_file()
    stored = json.loads((run / "run.json").read_text())["env_config"]
    assert stored["observation"] == {"controller": True, "route_frame": True, "time": True}
    assert stored["duration"] == 8.0
    assert main(["train", "--resume", str(run), "--timesteps", "150", "--no-progress"]) == 0
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["num_timesteps"] == 150

    capsys.readouterr()
    model = f"hctrl:{run / 'model.zip'}"
    plain = tmp_path / "plain"
    assert main(["evaluate", "--scenario", "roundabout", "--policies", model, "--episodes", "1",
                 "--out", str(plain), "--no-progress"]) == 2
    assert "does not match the environment's" in capsys.readouterr().err
    assert not plain.exists()

    out = tmp_path / "eval"
    policies = f"{model},cilqr:3,random,sumo"
    assert main(["evaluate", "--scenario", "roundabout", "--policies", policies, "--episodes", "2", "--seed", "5",
                 "--env-config", str(env_config), "--out", str(out), "--json", "--no-progress"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(result["policies"]) == policies.split(",")
    assert result["env_config"]["observation"]["time"] is True
    for name, row in result["policies"].items():
        assert 0.0 <= row["completion_rate"] <= 1.0, name
        assert 0.0 <= row["collision_rate"] <= 1.0, name
        assert row["avg_return"] == pytest.approx(row["avg_return"]), name  # a number, not NaN
    assert {p.name for p in out.iterdir()} >= {"results.md", "results.csv", "results.json"}
    table = (out / "results.md").read_text()
    assert all(name.split(":")[0] in table for name in policies.split(","))
    for journal in (out / "episodes").iterdir():  # the 8 s limit of the file, not the default 50 s
        episodes = [json.loads(line) for line in journal.read_text().splitlines()[1:]]
        assert len(episodes) == 2 and all(e["duration"] <= 8.0 + 1e-9 for e in episodes), journal.name
    # the journals name the env config: resuming them without it is refused, nothing rewritten
    before = {p.name: p.read_bytes() for p in (out / "episodes").iterdir()}
    assert main(["evaluate", "--scenario", "roundabout", "--policies", "cilqr:3", "--episodes", "2", "--seed", "5",
                 "--out", str(out), "--no-progress"]) == 2
    assert "holds episodes of" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in (out / "episodes").iterdir()} == before
