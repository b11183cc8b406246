"""Training: the run spec, checkpoints, resume after SIGKILL, evaluation callback, determinism, final files."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import DQN

from hctrl_sumo.agents.callbacks import greedy_episode
from hctrl_sumo.agents.ddqn import DoubleDQN, DuelingHead
from hctrl_sumo.agents.policies import make_policies
from hctrl_sumo.agents.runspec import RunSpec, load_run_spec, run_spec_toml, with_overrides
from hctrl_sumo.agents.train import resume, train
from hctrl_sumo.cli import main
from hctrl_sumo.errors import ConfigError, PolicyError, SpecError
from tiny_env import CrossingEnv


def test_default_run_toml_documents_the_dataclass_defaults():
    assert load_run_spec() == RunSpec()
    assert RunSpec().hidden_layers == (256, 256)


def test_partial_spec_keeps_defaults_and_round_trips(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[run]\nalgo = "dqn"\nhidden_layers = [64, 32]\nlearning_rate = 1e-3\n')
    spec = load_run_spec(p)
    assert (spec.algo, spec.hidden_layers, spec.learning_rate, spec.batch_size) == ("dqn", (64, 32), 1e-3, 64)
    q = tmp_path / "back.toml"
    q.write_text(run_spec_toml(spec))
    assert load_run_spec(q) == spec


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('algo = "ppo"', "s.toml: run.algo: expected one of ddqn, dqn, got 'ppo'"),
        ("batch_size = 0", "s.toml: run.batch_size: expected a positive value, got 0"),
        ("gamma = 1.5", "s.toml: run.gamma: expected a value <= 1.0, got 1.5"),
        ("hidden_layers = []", "s.toml: run.hidden_layers: expected at least one value"),
        ("learning_rat = 0.1", "s.toml: run: unknown key 'learning_rat'"),
        ("exploration_final_eps = 0.9\nexploration_initial_eps = 0.5", "must not exceed exploration_initial_eps"),
    ],
)
def test_bad_spec_names_file_and_key(tmp_path, body, message):
    p = tmp_path / "s.toml"
    p.write_text("[run]\n" + body + "\n")
    with pytest.raises(SpecError) as exc:
        load_run_spec(p)
    assert message in str(exc.value) and "\n" not in str(exc.value)


# ---- training runs on the tiny crossing env (tests/tiny_env.py) ----

TINY = "tiny_env:Crossing-v0"
SMALL = RunSpec(hidden_layers=(32, 32), learning_starts=50, buffer_size=1_000, batch_size=32, checkpoint_every=100,
                eval_every=100, eval_episodes=3, target_update_interval=50)
TESTS_DIR = Path(__file__).resolve().parent


def _params(path: Path) -> dict[str, np.ndarray]:
    model = DoubleDQN.load(path, device="cpu")
    return {k: v.numpy() for k, v in model.policy.state_dict().items()}


def _eval_steps(out: Path) -> list[int]:
    with (out / "evaluations.csv").open() as fh:
        return [int(row["timesteps"]) for row in csv.DictReader(fh)]


def _tensorboard_tags(folder: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return set(events.Tags()["scalars"])


def test_train_writes_model_spec_command_checkpoints_and_evaluations(tmp_path):
    out = tmp_path / "run"
    model_path = train(TINY, {"duration": 20.0}, SMALL, 300, 1, 0, out, progress=False, command="hctrl train x")
    assert model_path == out / "model.zip"
    model = DoubleDQN.load(model_path, device="cpu")
    assert model.num_timesteps == 300 and model.policy_kwargs["net_arch"] == [32, 32]
    assert load_run_spec(out / "run.toml") == SMALL
    assert (out / "command.txt").read_text() == "hctrl train x\n"
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["num_timesteps"] == 300
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "latest.json", "rl_model_300_steps.zip", "rl_model_replay_buffer_300_steps.pkl"]
    assert _eval_steps(out) == [100, 200, 300]
    with (out / "evaluations.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        assert 0.0 <= float(row["completion_rate"]) <= 1.0 and 0.0 <= float(row["collision_rate"]) <= 1.0
        assert int(row["episodes"]) == 3
    # SB3's EvalCallback files and logger keys, for SB3's and rl-zoo3's tools
    with np.load(out / "evaluations.npz") as npz:
        assert npz["timesteps"].tolist() == [100, 200, 300]
        assert npz["results"].shape == npz["ep_lengths"].shape == npz["successes"].shape == (3, 3)
        means = npz["results"].mean(axis=1)
        assert np.allclose(means, [float(r["mean_return"]) for r in rows])
        assert np.allclose(npz["ep_lengths"].mean(axis=1), [float(r["mean_length"]) for r in rows])
        assert npz["successes"].mean(axis=1).tolist() == [float(r["completion_rate"]) for r in rows]
    best = DoubleDQN.load(out / "best_model.zip", device="cpu")
    assert best.num_timesteps == [100, 200, 300][int(np.argmax(means))]
    tags = _tensorboard_tags(out / "tb" / "run_1")
    assert {"eval/mean_reward", "eval/mean_ep_length", "eval/success_rate", "rollout/success_rate"} <= tags
    assert "eval/mean_return" not in tags
    # a fresh run never overwrites an existing one
    with pytest.raises(ConfigError, match="already holds a training run"):
        train(TINY, {"duration": 20.0}, SMALL, 300, 1, 0, out, progress=False)


def test_evaluations_during_training_are_on_the_training_split(tmp_path):
    """best_model.zip is chosen on these evaluations: they are the seeded greedy episodes of the training split
    (the tiny env's two splits start their crossing windows differently), never the test split's."""
    out = tmp_path / "run"
    train(TINY, {"duration": 20.0}, SMALL, 200, 1, 0, out, progress=False)
    model = DoubleDQN.load(out / "best_model.zip", device="cpu")
    with np.load(out / "evaluations.npz") as npz:
        logged = npz["results"][int(np.argmax(npz["results"].mean(axis=1)))].tolist()  # best_model.zip's evaluation
    returns = {split: [greedy_episode(model, CrossingEnv({"duration": 20.0, "split": split}),
                                      SMALL.eval_seed + i)[0] for i in range(SMALL.eval_episodes)]
               for split in ("train", "test")}
    assert returns["train"] == logged and returns["test"] != logged


def test_one_env_cpu_training_is_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        train(TINY, None, SMALL, 250, 1, 7, out, progress=False, command="same")
    assert (a / "evaluations.csv").read_bytes() == (b / "evaluations.csv").read_bytes()
    pa, pb = _params(a / "model.zip"), _params(b / "model.zip")
    assert all(np.array_equal(pa[k], pb[k]) for k in pa)
    c = tmp_path / "c"
    train(TINY, None, SMALL, 250, 1, 8, c, progress=False)
    assert not all(np.array_equal(pa[k], v) for k, v in _params(c / "model.zip").items())


def test_held_exploration_run_is_deterministic_changes_training_and_resumes(tmp_path):
    spec = dataclasses.replace(SMALL, exploration_hold=5, eval_every=0)
    runs = {name: tmp_path / name for name in ("a", "b", "plain")}
    for name, out in runs.items():
        train(TINY, None, spec if name != "plain" else dataclasses.replace(spec, exploration_hold=1), 200, 1, 7,
              out, progress=False)
    pa, pb, plain = (_params(runs[n] / "model.zip") for n in ("a", "b", "plain"))
    assert all(np.array_equal(pa[k], pb[k]) for k in pa)
    assert not all(np.array_equal(pa[k], v) for k, v in plain.items())  # other actions were explored
    assert load_run_spec(runs["a"] / "run.toml").exploration_hold == 5
    resume(runs["a"], progress=False, timesteps=300)
    assert DoubleDQN.load(runs["a"] / "model.zip", device="cpu").num_timesteps == 300


def test_sigkill_half_way_then_resume_reaches_the_same_total(tmp_path):
    out = tmp_path / "run"
    spec = dataclasses.replace(SMALL, checkpoint_every=50)
    code = (
        "from hctrl_sumo.agents.train import train\n"
        "from hctrl_sumo.agents.runspec import load_run_spec\n"
        f"train({TINY!r}, {{'step_seconds': 0.01}}, load_run_spec({str(tmp_path / 'spec.toml')!r}), 300, 1, 3,"
        f" {str(out)!r}, progress=False, command='first')\n"
    )
    (tmp_path / "spec.toml").write_text(run_spec_toml(spec))
    env = {**os.environ, "PYTHONPATH": str(TESTS_DIR)}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    latest = out / "checkpoints" / "latest.json"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if latest.is_file() and json.loads(latest.read_text())["num_timesteps"] >= 150:
                break
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its env processes
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "training finished before it could be killed"
    assert not (out / "model.zip").exists()
    stopped_at = json.loads(latest.read_text())["num_timesteps"]
    assert 150 <= stopped_at < 300

    resume(out, progress=False, command="second")
    model = DoubleDQN.load(out / "model.zip", device="cpu")
    assert model.num_timesteps == 300
    assert json.loads(latest.read_text())["num_timesteps"] == 300
    assert _eval_steps(out) == [100, 200, 300]  # no duplicate rows from the steps redone after the checkpoint
    assert (out / "command.txt").read_text() == "first\nsecond\n"
    assert [p.name for p in (out / "tb").iterdir()] == ["run_1"]  # the same TensorBoard curve goes on
    assert {p.name for p in (out / "monitor").iterdir()} == {"from0.env0.monitor.csv",
                                                              f"from{stopped_at}.env0.monitor.csv"}
    # the replay buffer came back: it holds the steps before the checkpoint plus those after
    buffer_model = DoubleDQN.load(out / "checkpoints" / "rl_model_300_steps.zip", device="cpu")
    buffer_model.load_replay_buffer(out / "checkpoints" / "rl_model_replay_buffer_300_steps.pkl")
    assert buffer_model.replay_buffer.size() == 300


def test_resume_with_other_arguments_is_refused(tmp_path):
    out = tmp_path / "run"
    train(TINY, None, SMALL, 120, 1, 0, out, progress=False)
    with pytest.raises(ConfigError, match=r"run.json: seed is 0, the resumed run asks for 5"):
        train(TINY, None, SMALL, 120, 1, 5, out, resume=True, progress=False)
    with pytest.raises(ConfigError, match="not a training run folder"):
        resume(tmp_path / "nothing", progress=False)


def test_parallel_workers_restart_after_a_simulation_error(tmp_path):
    out = tmp_path / "run"
    spec = dataclasses.replace(SMALL, eval_every=0)
    # worker 0's first episode (seed 4) fails at its third step; the run goes on to the full total
    train(TINY, {"fail_seeds": [4]}, spec, 200, 2, 4, out, progress=False)
    assert DoubleDQN.load(out / "model.zip", device="cpu").num_timesteps == 200
    assert not (out / "evaluations.csv").exists()
    with (out / "monitor" / "from0.env0.monitor.csv").open() as fh:
        fh.readline()  # the Monitor's JSON header
        first = next(csv.DictReader(fh))
    with (out / "monitor" / "from0.env1.monitor.csv").open() as fh:
        fh.readline()
        other = next(csv.DictReader(fh))
    assert int(first["l"]) == 3 and int(other["l"]) > 3


# ---- baseline and model policies ----

BANK = {0.0: 0, 2.0: 1, 4.0: 2}  # the tiny env's reference speeds -> action index


def _spaces():
    env = CrossingEnv()
    return env.observation_space, env.action_space


def test_cilqr_random_and_sumo_policies():
    obs_space, act_space = _spaces()
    policies = make_policies("cilqr:4, cilqr:0,random,sumo", obs_space, act_space, BANK)
    assert list(policies) == ["cilqr:4", "cilqr:0", "random", "sumo"]
    assert policies["cilqr:4"].predict(None, {}) == 2 and policies["cilqr:0"].predict(None, {}) == 0
    rnd = policies["random"]
    draws = []
    for seed in (11, 12, 11):
        rnd.reset(seed)
        draws.append([rnd.predict(None, {}) for _ in range(50)])
    assert draws[0] == draws[2] != draws[1]  # the episode seed alone fixes the switching sequence
    assert set(draws[0]) == {0, 1, 2}
    assert policies["sumo"].env_config == {"ego_driver": "sumo"}
    assert all(p.env_config == {} for n, p in policies.items() if n != "sumo")


@pytest.mark.parametrize("dueling", [False, True])
def test_model_policy_acts_greedily(tmp_path, dueling):
    out = tmp_path / "run"
    train(TINY, None, dataclasses.replace(SMALL, eval_every=0, dueling=dueling), 120, 1, 0, out, progress=False)
    obs_space, act_space = _spaces()
    policy = make_policies(f"hctrl:{out / 'model.zip'}", obs_space, act_space, BANK)[f"hctrl:{out / 'model.zip'}"]
    model = DoubleDQN.load(out / "model.zip", device="cpu")
    assert isinstance(model.q_net.q_net, DuelingHead) is dueling  # the spec's network is the one trained and saved
    obs = np.array([0.1, 0.5, 0.2, 0.5], dtype=np.float32)
    q = model.q_net(model.policy.obs_to_tensor(obs)[0]).detach().numpy()[0]
    assert policy.predict(obs, {}) == int(np.argmax(q))
    # with an action mask: the best Q-value among the controllers the mask leaves, whichever it leaves
    masked = make_policies(f"hctrl+failure:{out / 'model.zip'}", obs_space, act_space, BANK)
    (name, policy), = masked.items()
    assert name == f"hctrl+failure:{out / 'model.zip'}" and policy.env_config == {"action": {"mask": "failure"}}
    planned = make_policies(f"hctrl+plan:{out / 'model.zip'}", obs_space, act_space, BANK)
    assert [p.env_config for p in planned.values()] == [{"action": {"mask": "plan"}}]
    assert policy.predict(obs, {"action_mask": np.ones(3, dtype=bool)}) == int(np.argmax(q))
    best = int(np.argmax(q))
    allowed = np.arange(3) != best
    assert policy.predict(obs, {"action_mask": allowed}) == int(np.flatnonzero(allowed)[np.argmax(q[allowed])])
    assert [policy.predict(obs, {"action_mask": np.arange(3) == k}) for k in range(3)] == [0, 1, 2]


def test_a_guarded_controller_gives_way_to_the_nearest_one_the_mask_leaves():
    policies = make_policies("cilqr+plan:2,cilqr+failure:4,cilqr:2", *_spaces(), BANK)
    guarded, fallback, fixed = policies.values()
    assert [p.env_config for p in policies.values()] == [{"action": {"mask": "plan"}},
                                                        {"action": {"mask": "failure"}}, {}]
    obs = np.zeros(4, dtype=np.float32)
    masks = [np.array(m, dtype=bool) for m in ([1, 1, 1], [1, 0, 1], [0, 0, 1], [1, 1, 0], [1, 0, 0])]
    # 2 m/s while allowed; else 0 and 4 are as near, and the slower goes first; else what is left
    assert [guarded.predict(obs, {"action_mask": m}) for m in masks] == [1, 0, 2, 1, 0]
    # 4 m/s while allowed; else 2 m/s, then 0
    assert [fallback.predict(obs, {"action_mask": m}) for m in masks] == [2, 2, 2, 1, 0]
    assert fixed.env_config == {} and [fixed.predict(obs, {}) for _ in masks] == [1] * 5


@pytest.mark.parametrize(
    ("names", "message"),
    [
        ("cilqr:5", "policy 'cilqr:5': no controller with v_ref 5 m/s in the bank (0, 2, 4)"),
        ("cilqr:fast", "policy 'cilqr:fast': expected cilqr:<reference speed in m/s>"),
        ("greedy", "unknown policy 'greedy' (expected hctrl:PATH, hctrl+MODE:PATH, cilqr:K, "
         "cilqr+MODE:K, cilqr:all, fixed:NAME, fixed:K, random or sumo)"),
        ("random,random", "policy 'random' given twice"),
        (" , ", "no policies given"),
        ("hctrl:/nonexistent/model.zip", "/nonexistent/model.zip: model file not found"),
        ("hctrl+safe:m.zip", "policy 'hctrl+safe:m.zip': unknown action mask 'safe' (expected one of "
                             "hctrl+failure:PATH, hctrl+plan:PATH)"),
        ("hctrl+:m.zip", "policy 'hctrl+:m.zip': unknown action mask '' (expected one of "
                         "hctrl+failure:PATH, hctrl+plan:PATH)"),
        ("cilqr+safe:2", "policy 'cilqr+safe:2': unknown action mask 'safe' (expected one of "
                         "cilqr+failure:K, cilqr+plan:K)"),
        ("cilqr+plan:fast", "policy 'cilqr+plan:fast': expected cilqr+plan:<reference speed in m/s>"),
        ("cilqr+plan:5", "policy 'cilqr+plan:5': no controller with v_ref 5 m/s in the bank (0, 2, 4)"),
    ],
)
def test_bad_policy_names(names, message):
    with pytest.raises(PolicyError) as exc:
        make_policies(names, *_spaces(), BANK)
    assert str(exc.value) == message


def test_model_for_another_env_is_refused(tmp_path):
    other = DoubleDQN("MlpPolicy", "CartPole-v1", device="cpu", buffer_size=10)
    other.save(tmp_path / "cartpole.zip")
    with pytest.raises(PolicyError) as exc:
        make_policies(f"hctrl:{tmp_path / 'cartpole.zip'}", *_spaces(), BANK)
    msg = str(exc.value)
    assert msg.startswith(f"{tmp_path / 'cartpole.zip'}: the model's observation space Box(")
    assert "does not match the environment's Box(-10.0, 10.0, (4,), float32)" in msg and "\n" not in msg
    (tmp_path / "junk.zip").write_bytes(b"not a model")
    with pytest.raises(PolicyError, match="junk.zip: not a stable-baselines3 model \\(not a zip file\\)$"):
        make_policies(f"hctrl:{tmp_path / 'junk.zip'}", *_spaces(), BANK)


def test_train_cli_bad_input_one_line_no_output(tmp_path, capsys):
    out = tmp_path / "run"
    bad = tmp_path / "bad.toml"
    bad.write_text("[run]\nbatch_size = -1\n")
    cases = [
        (["--scenario", "intersection", "--timesteps", "10", "--out", str(out), "--spec", str(bad)],
         f"hctrl: error: {bad}: run.batch_size: expected a positive value, got -1\n"),
        (["--scenario", "nowhere", "--timesteps", "10", "--out", str(out)], "hctrl: error: unknown scenario 'nowhere'"),
        (["--timesteps", "10"], "hctrl: error: hctrl train needs --scenario, --out (or --resume DIR)\n"),
        (["--resume", str(tmp_path / "none")], f"hctrl: error: {tmp_path / 'none'}: not a training run folder"),
    ]
    for argv, message in cases:
        assert main(["train", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith(message) and err.count("\n") == 1
        assert not out.exists()


@pytest.mark.parametrize("n_envs", [1, 2])
def test_bad_env_config_leaves_no_run_folder(tmp_path, n_envs):
    out = tmp_path / "run"
    spec = dataclasses.replace(SMALL, eval_every=0)
    with pytest.raises(ConfigError, match="^config: unknown key 'bogus'$"):
        train(TINY, {"bogus": 1}, spec, 100, n_envs, 0, out, progress=False)
    assert not out.exists()


def test_evaluation_during_training_survives_a_failing_simulator(tmp_path):
    out = tmp_path / "run"
    failing = {"split": "test", "fail_seeds": [SMALL.eval_seed + 1]}
    train(TINY, None, SMALL, 200, 1, 0, out, progress=False, eval_env_config=failing)
    with (out / "evaluations.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["timesteps"], r["episodes"], r["failed"]) for r in rows] == [("100", "3", "1"), ("200", "3", "1")]
    assert all(math.isfinite(float(r["mean_return"])) for r in rows)


def test_train_json_prints_the_model_and_the_last_evaluation(tmp_path, capsys):
    out = tmp_path / "run"
    train(TINY, None, SMALL, 200, 1, 0, out, progress=False)
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--json"]) == 0  # the run is complete: nothing more to train
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    with (out / "evaluations.csv").open() as fh:
        last = list(csv.DictReader(fh))[-1]
    assert printed["model"] == str(out / "model.zip")
    assert printed["evaluation"]["timesteps"] == 200 and printed["evaluation"]["episodes"] == 3
    assert printed["evaluation"]["mean_return"] == pytest.approx(float(last["mean_return"]))
    assert main(["train", "--resume", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out / 'model.zip'}: last evaluation at 200 steps, mean return ")


def test_resume_finds_checkpoints_of_the_old_names(tmp_path):
    out = tmp_path / "run"
    train(TINY, None, dataclasses.replace(SMALL, eval_every=0), 100, 1, 0, out, progress=False)
    ckpt = out / "checkpoints"
    (ckpt / "rl_model_100_steps.zip").rename(ckpt / "model_100.zip")
    (ckpt / "rl_model_replay_buffer_100_steps.pkl").rename(ckpt / "replay_buffer_100.pkl")
    (ckpt / "latest.json").write_text(json.dumps({"num_timesteps": 100, "model": "model_100.zip",
                                                  "replay_buffer": "replay_buffer_100.pkl"}))
    (out / "model.zip").unlink()
    resume(out, progress=False, timesteps=150)
    assert DoubleDQN.load(out / "model.zip", device="cpu").num_timesteps == 150
    assert sorted(p.name for p in ckpt.iterdir()) == [
        "latest.json", "rl_model_150_steps.zip", "rl_model_replay_buffer_150_steps.pkl"]


@pytest.mark.parametrize(("sets", "message"), [
    (["batch_size=0"], "hctrl: error: --set: run.batch_size: expected a positive value, got 0\n"),
    (["gama=0.9"], "hctrl: error: --set: run: unknown key 'gama' (expected one of: algo, "),
    (["gamma"], "hctrl: error: --set 'gamma': expected KEY=VALUE\n"),
    (["hidden_layers=[64, -1]"], "hctrl: error: --set: run.hidden_layers: expected a positive value, got -1\n"),
    (["algo=ppo"], "hctrl: error: --set: run.algo: expected one of ddqn, dqn, got 'ppo'\n"),
    (["exploration_initial_eps=0.01"], "hctrl: error: --set: run: exploration_final_eps must not exceed"),
])
def test_bad_set_override_is_one_line_and_writes_nothing(tmp_path, capsys, sets, message):
    out = tmp_path / "run"
    argv = ["train", "--scenario", "roundabout", "--timesteps", "10", "--out", str(out)]
    assert main([*argv, *(a for s in sets for a in ("--set", s))]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1, err
    assert not out.exists()


def test_set_overrides_apply_over_the_spec_file(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[run]\ngamma = 0.9\nbatch_size = 16\n")
    got = with_overrides(load_run_spec(spec), ["batch_size=8", "hidden_layers=[64,64]", "algo=dqn", "dueling=true"])
    assert (got.gamma, got.batch_size, got.hidden_layers, got.algo, got.dueling) == (0.9, 8, (64, 64), "dqn", True)


def test_resume_refuses_set_and_bad_devices(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path), "--set", "gamma=0.9"]) == 2
    assert "keeps the run's spec and env config; drop --set" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train", "--resume", str(tmp_path), "--device", "gpu0"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.endswith("invalid torch device 'gpu0' (e.g. cpu, cuda, cuda:1, auto)\n")


# ---- rl-zoo3 ----

ROOT = TESTS_DIR.parent


def test_zoo_hyperparams_are_the_shipped_run_spec():
    import yaml

    zoo = yaml.safe_load((ROOT / "hyperparams" / "dqn.yml").read_text())
    spec = load_run_spec(ROOT / "models" / "run.toml")
    assert set(zoo) == {"hctrl/Roundabout-v0", "hctrl/Intersection-v0"}
    for params in zoo.values():
        assert params["policy"] == ("hctrl_sumo.agents.ddqn.DuelingDQNPolicy" if spec.dueling else "MlpPolicy")
        assert params["policy_kwargs"] == f"dict(net_arch={list(spec.hidden_layers)})"
        for key, value in params.items():
            if key not in ("policy", "policy_kwargs", "n_timesteps"):
                assert getattr(spec, key) == value, key
        # every hyperparameter of the algorithm is there (the rest of the spec is hctrl's: evaluation, hold)
        assert set(_ALGO_KEYS) <= set(params)


_ALGO_KEYS = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "gamma", "train_freq",
              "gradient_steps", "n_steps", "target_update_interval", "exploration_fraction",
              "exploration_initial_eps", "exploration_final_eps", "max_grad_norm")


@pytest.mark.slow
def test_rl_zoo3_trains_the_roundabout_with_the_shipped_hyperparams(tmp_path):
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "dqn", "--env", "hctrl/Roundabout-v0",
           "--gym-packages", "hctrl_sumo.envs", "-conf", str(ROOT / "hyperparams" / "dqn.yml"), "-n", "20",
           "--eval-freq", "20", "--eval-episodes", "1", "--env-kwargs", "config:dict(duration=5.0)",
           "--eval-env-kwargs", "config:dict(duration=5.0)",
           "--hyperparams", "learning_starts:10", "batch_size:8", "buffer_size:100", "-f", "logs", "--seed", "0"]
    run = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert run.returncode == 0, run.stderr[-2000:]
    folder = tmp_path / "logs" / "dqn" / "hctrl-Roundabout-v0_1"
    with warnings.catch_warnings():  # SB3's load warns that a saved n-step buffer's n_steps is not re-applied
        warnings.simplefilter("ignore", UserWarning)
        model = DQN.load(folder / "hctrl-Roundabout-v0.zip", device="cpu")
    assert model.num_timesteps == 20 and isinstance(model.q_net.q_net, DuelingHead) and model.n_steps == 3
    with np.load(folder / "evaluations.npz") as npz:
        assert npz["timesteps"].tolist() == [20] and npz["ep_lengths"].tolist() == [[5]]
    assert (folder / "best_model.zip").is_file()
    assert "Retrying" not in run.stdout + run.stderr and "Traceback" not in run.stderr


def test_init_starts_from_the_models_weights_and_a_run_of_another_network_is_refused(tmp_path):
    base = train(TINY, None, SMALL, 120, 1, 3, tmp_path / "base", progress=False)
    no_updates = dataclasses.replace(SMALL, learning_starts=1_000, eval_every=0)
    tuned = train(TINY, None, no_updates, 60, 1, 5, tmp_path / "tuned", progress=False, init=base)
    start, after = _params(base), _params(tuned)
    online = [k for k in start if k.startswith("q_net.")]
    assert online and all(np.array_equal(start[k], after[k]) for k in online)  # no update yet: the init's network
    assert json.loads((tmp_path / "tuned" / "run.json").read_text())["init"] == str(base)
    other = dataclasses.replace(no_updates, hidden_layers=(16,))
    with pytest.raises(ConfigError, match="its network is not the run spec's"):
        train(TINY, None, other, 60, 1, 5, tmp_path / "other", progress=False, init=base)
    assert not (tmp_path / "other").exists()
    with pytest.raises(ConfigError, match="nope.zip: model file not found"):
        train(TINY, None, no_updates, 60, 1, 5, tmp_path / "deep" / "missing", progress=False,
              init=tmp_path / "nope.zip")
    assert not (tmp_path / "deep").exists()  # refused before any folder was made
