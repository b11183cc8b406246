"""One coordinator trained in several scenarios: one env per scenario in the vector env."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hctrl_sumo.agents.env_factory import scenario_envs
from hctrl_sumo.agents.runspec import RunSpec
from hctrl_sumo.agents.train import resume, train
from hctrl_sumo.cli import main
from hctrl_sumo.errors import ConfigError

TINY = "tiny_env:Crossing-v0"
SMALL = RunSpec(hidden_layers=(16, 16), learning_starts=20, buffer_size=500, batch_size=16, checkpoint_every=40,
                eval_every=0, target_update_interval=20)


def _monitor_env_ids(out: Path) -> list[str]:
    """The env id each vector-env worker's monitor file names, in worker order."""
    files = sorted((out / "monitor").glob("from0.env*.monitor.csv"))
    return [json.loads(f.read_text().splitlines()[0][1:])["env_id"] for f in files]


def _episodes_in(out: Path, rank: int) -> list[float]:
    lines = (out / "monitor" / f"from0.env{rank}.monitor.csv").read_text().splitlines()[2:]
    return [float(line.split(",")[1]) for line in lines]  # episode lengths


def test_two_scenarios_one_env_each_recorded_and_resumed(tmp_path):
    out = tmp_path / "run"
    # two "scenarios" of the tiny env: episodes of 3 s in one, of 8 s in the other
    model = train(TINY, {"duration": 3.0}, SMALL, 60, 2, 0, out, progress=False,
                  more_envs=[(TINY, {"duration": 8.0})])
    assert model.is_file()
    record = json.loads((out / "run.json").read_text())
    assert record["more_envs"] == [[TINY, {"duration": 8.0}]] and record["n_envs"] == 2
    short, long = _episodes_in(out, 0), _episodes_in(out, 1)
    assert short and long and max(short) <= 3 < max(long)  # env 0 in the first scenario, env 1 in the second
    resume(out, progress=False, timesteps=100)  # the stored scenarios come back
    assert json.loads((out / "run.json").read_text())["more_envs"] == [[TINY, {"duration": 8.0}]]
    with pytest.raises(ConfigError, match="more_envs is .*, the resumed run asks for None"):
        train(TINY, {"duration": 3.0}, SMALL, 120, 2, 0, out, resume=True, progress=False)


def test_envs_must_share_out_evenly_among_the_scenarios(tmp_path):
    for n_envs in (1, 3):
        with pytest.raises(ConfigError, match=f"n_envs {n_envs}: one coordinator for 2 scenarios needs a multiple of 2"):
            train(TINY, None, SMALL, 40, n_envs, 0, tmp_path / "r", progress=False, more_envs=[(TINY, None)])
        assert not (tmp_path / "r").exists()


def test_scenario_list_is_checked():
    assert [e for e, _ in scenario_envs("intersection, roundabout", None)] == [
        "hctrl/Intersection-v0", "hctrl/Roundabout-v0"]
    with pytest.raises(ConfigError, match="expected one or more different scenarios"):
        scenario_envs("intersection,intersection", None)
    with pytest.raises(ConfigError, match="expected one or more different scenarios"):
        scenario_envs("intersection,", None)
    with pytest.raises(ConfigError, match="not of several"):
        scenario_envs("intersection,roundabout", None, fold=1)


@pytest.mark.slow
def test_train_cli_on_both_bundled_scenarios(tmp_path):
    spec = tmp_path / "small.toml"
    spec.write_text("[run]\nhidden_layers = [16, 16]\nlearning_starts = 5\nbuffer_size = 100\nbatch_size = 4\n"
                    "checkpoint_every = 1000\neval_every = 0\n")
    config = tmp_path / "short.toml"
    config.write_text("duration = 3.0\n")
    out = tmp_path / "run"
    rc = main(["train", "--scenario", "intersection,roundabout", "--spec", str(spec), "--env-config", str(config),
               "--timesteps", "12", "--n-envs", "2", "--out", str(out), "--no-progress"])
    assert rc == 0 and (out / "model.zip").is_file()
    assert _monitor_env_ids(out) == ["hctrl/Intersection-v0", "hctrl/Roundabout-v0"]
    assert all(_episodes_in(out, rank) for rank in (0, 1))  # both finished episodes
