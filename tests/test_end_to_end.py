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
checkpoint_every = 100
eval_every = 0
"""


def test_train_resume_evaluate_on_the_bundled_roundabout(tmp_path, capsys):
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL_RUN)
    run = tmp_path / "run"
    assert main(["train", "--scenario", "roundabout", "--spec", str(spec), "--timesteps", "200", "--seed", "1",
                 "--out", str(run), "--no-progress"]) == 0
    for name in ("model.zip", "run.toml", "command.txt"):
        assert (run / name).is_file()
    assert main(["train", "--resume", str(run), "--timesteps", "300", "--no-progress"]) == 0
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["num_timesteps"] == 300

    capsys.readouterr()
    out = tmp_path / "eval"
    policies = f"hctrl:{run / 'model.zip'},cilqr:3,random,sumo"
    assert main(["evaluate", "--scenario", "roundabout", "--policies", policies, "--episodes", "3", "--seed", "5",
                 "--out", str(out), "--json", "--no-progress"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(result["policies"]) == policies.split(",")
    for name, row in result["policies"].items():
        assert 0.0 <= row["completion_rate"] <= 1.0, name
        assert 0.0 <= row["collision_rate"] <= 1.0, name
        assert row["avg_return"] == pytest.approx(row["avg_return"]), name  # a number, not NaN
    assert {p.name for p in out.iterdir()} >= {"results.md", "results.csv", "results.json"}
    table = (out / "results.md").read_text()
    assert all(name.split(":")[0] in table for name in policies.split(","))
