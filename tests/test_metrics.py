"""Episode metrics, aggregation with Wilson intervals, result tables, and the evaluation runner."""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console

from hctrl_sumo.agents.ddqn import DoubleDQN
from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env
from hctrl_sumo.agents.policies import EnvDriverPolicy, make_policies
from hctrl_sumo.agents.runspec import RunSpec
from hctrl_sumo.agents.train import train
from hctrl_sumo.cli import main
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.eval.evaluate import evaluate
from hctrl_sumo.eval.journal import journal_path
from hctrl_sumo.eval.metrics import EpisodeMetrics, aggregate, episode_metrics, failed_episode, wilson_interval
from hctrl_sumo.eval.table import console_table, print_results, write_results


def _step(t0: float, accel: list[float], ttc: list[float], **info):
    n = len(accel)
    t = t0 + 0.1 * np.arange(1, n + 1)
    subs = {"t": t, "x": np.zeros(n), "y": np.zeros(n), "v": np.ones(n), "psi": np.zeros(n),
            "accel": np.asarray(accel, dtype=float), "steer": np.zeros(n), "ttc": np.asarray(ttc, dtype=float)}
    base = {"crashed": False, "completed": False, "progress": 0.5, "controller": 0, "speed": 1.0, "end": None,
            "rewards": {}}
    return {**base, **info, "substeps": subs}


def test_episode_metrics_by_hand():
    a1 = [1.0] * 5 + [-2.0] * 5  # one jump of -3 m/s^2 in 0.1 s
    a2 = [-4.0] * 10  # a jump of -2 at the boundary, then constant
    infos = [_step(0.0, a1, [np.inf] * 4 + [3.0, 2.5, 2.0, 2.2, np.inf, np.inf]),
             _step(1.0, a2, [1.5] + [np.inf] * 9, completed=True, progress=1.0)]
    m = episode_metrics(4, 104, [0.25, 1.5], infos)
    assert (m.episode, m.seed, m.steps, m.completed, m.crashed, m.failed) == (4, 104, 2, True, False, False)
    assert m.episode_return == pytest.approx(1.75)
    assert m.duration == pytest.approx(2.0) and m.time_to_complete == pytest.approx(2.0)
    assert m.min_ttc == 1.5 and m.peak_decel == 4.0 and m.progress == 1.0 and m.reason == "completed"
    # jerks: 19 differences, two non-zero: -3/0.1 = -30 and -2/0.1 = -20
    assert m.rms_jerk == pytest.approx(math.sqrt((30.0**2 + 20.0**2) / 19))


def test_collision_mid_step_and_time_limit():
    infos = [_step(0.0, [0.0] * 10, [np.inf] * 10),
             _step(1.0, [-1.0, -1.0, -1.0], [0.4, 0.2, 0.0], crashed=True, end="collision")]
    m = episode_metrics(0, 0, [0.1, -1.0], infos)
    assert m.crashed and not m.completed and m.time_to_complete is None and m.reason == "collision"
    assert m.duration == pytest.approx(1.3) and m.min_ttc == 0.0 and m.peak_decel == 1.0
    timeout = episode_metrics(1, 1, [0.0], [_step(0.0, [0.5] * 10, [np.inf] * 10)], truncated=True)
    assert timeout.reason == "time limit" and timeout.peak_decel == 0.0 and timeout.min_ttc == math.inf


def test_wilson_interval_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(95, 100) == pytest.approx((0.88825, 0.97846), abs=1e-5)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def _episode(i, **kw):
    base = dict(episode=i, seed=i, reason="x", episode_return=float(i), steps=5, duration=5.0, progress=1.0,
                min_ttc=float(i + 1), peak_decel=float(i), rms_jerk=1.0)
    return EpisodeMetrics(**{**base, **kw})


def test_aggregate_leaves_failed_episodes_out_of_the_rates():
    eps = [_episode(0, crashed=True), _episode(1, completed=True, time_to_complete=10.0),
           _episode(2, completed=True, time_to_complete=20.0, min_ttc=math.inf), _episode(3),
           failed_episode(4, 4, "simulation error: libsumo died", steps=2)]
    row = aggregate(eps)
    assert (row["episodes"], row["failed"]) == (5, 1)
    assert row["collision_rate"] == 0.25 and row["completion_rate"] == 0.5
    assert (row["collision_ci_low"], row["collision_ci_high"]) == pytest.approx(wilson_interval(1, 4))
    assert row["avg_return"] == 1.5 and row["mean_time_to_complete"] == 15.0
    assert row["min_ttc_median"] == 3.0 and row["min_ttc_min"] == 1.0  # median of 1, 2, inf, 4
    assert row["peak_decel_mean"] == 1.5 and row["peak_decel_max"] == 3.0
    assert row["failures"] == {"simulation error: libsumo died": 1}
    nothing = aggregate([failed_episode(0, 0, "boom")])
    assert math.isnan(nothing["collision_rate"]) and nothing["failed"] == 1


def test_episode_json_round_trip_keeps_infinity():
    e = _episode(2, min_ttc=math.inf)
    text = json.dumps(e.to_json(), allow_nan=False)
    assert EpisodeMetrics.from_json(json.loads(text)) == e


def test_tables_in_three_formats(tmp_path):
    results = {"hctrl:m.zip": aggregate([_episode(0, completed=True, time_to_complete=9.0), _episode(1)]),
               "cilqr:9": aggregate([_episode(0, crashed=True, min_ttc=math.inf)])}
    paths = write_results(results, tmp_path, meta={"episodes": 2, "seed": 0})
    assert [p.name for p in paths] == ["results.md", "results.csv", "results.json"]
    data = json.loads((tmp_path / "results.json").read_text())
    assert list(data["policies"]) == ["hctrl:m.zip", "cilqr:9"] and data["seed"] == 0
    h = data["policies"]["hctrl:m.zip"]
    assert (h["avg_return"], h["completion_rate"], h["collision_rate"]) == (0.5, 0.5, 0.0)
    assert data["policies"]["cilqr:9"]["min_ttc_median"] is None  # inf: never on a collision course
    assert data["policies"]["cilqr:9"]["mean_time_to_complete"] is None
    rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert [r["policy"] for r in rows] == ["hctrl:m.zip", "cilqr:9"] and float(rows[1]["collision_rate"]) == 1.0
    md = (tmp_path / "results.md").read_text().splitlines()
    assert len(md[:md.index("")]) == 4 and md[2].startswith("| hctrl:m.zip | 0.50 | 0.00 [0.00, 0.66] | 0.50 [0.09, 0.91] | 9.0 |")
    buf = io.StringIO()
    Console(file=buf, width=250).print(console_table(results))
    row = next(line for line in buf.getvalue().splitlines() if "cilqr:9" in line)
    assert [cell.strip() for cell in row.split("│")[1:4]] == ["cilqr:9", "0.00", "1.00 [0.21, 1.00]"]


# ---- evaluation runner on the tiny crossing env (tests/tiny_env.py) ----

TINY = "tiny_env:Crossing-v0"
BANK = {0.0: 0, 2.0: 1, 4.0: 2}
TESTS_DIR = Path(__file__).resolve().parent


def tiny_env(overrides, **extra):
    return make_env(TINY, {"duration": 30.0, "split": "test", **extra, **overrides})


class FirstObservations:
    """Wraps a policy and records the first observation of every episode."""

    def __init__(self, inner):
        self.inner, self.env_config, self.first = inner, inner.env_config, {}
        self.identity = getattr(inner, "identity", None)
        self._seed = None

    def reset(self, seed):
        self._seed = seed
        self.inner.reset(seed)

    def predict(self, obs, info):
        self.first.setdefault(self._seed, obs.copy())
        return self.inner.predict(obs, info)


def _journal_lines(out, name):
    return journal_path(out, name).read_text().splitlines()


def test_evaluate_end_to_end_with_a_trained_model(tmp_path):
    run = tmp_path / "run"
    train(TINY, None, RunSpec(hidden_layers=(16, 16), learning_starts=50, buffer_size=500, eval_every=0,
                              checkpoint_every=1000), 150, 1, 0, run, progress=False)
    env = tiny_env({})
    names = f"hctrl:{run / 'model.zip'},cilqr:0,cilqr:4,random"
    policies = {n: FirstObservations(p) for n, p in
                make_policies(names, env.observation_space, env.action_space, BANK).items()}
    policies["rule"] = FirstObservations(EnvDriverPolicy({"ego_driver": "rule"}))
    out = tmp_path / "eval"
    results = evaluate(tiny_env, policies, episodes=4, seed=50, out_dir=out, progress=False)

    data = json.loads((out / "results.json").read_text())
    assert list(data["policies"]) == [*names.split(","), "rule"] and (data["episodes"], data["seed"]) == (4, 50)
    for name, row in data["policies"].items():
        assert {"avg_return", "collision_rate", "completion_rate", "collision_ci_low"} <= set(row)
        assert row["avg_return"] == pytest.approx(results[name]["avg_return"])
        lines = _journal_lines(out, name)
        assert json.loads(lines[0]) == {"policy": name, "seed": 50, "identity": policies[name].identity,
                                        "episodes_of": None}
        assert len(lines) == 5
        assert [json.loads(ln)["seed"] for ln in lines[1:]] == [50, 51, 52, 53]
    # the same four episodes for every policy
    for seed in range(50, 54):
        firsts = [p.first[seed] for p in policies.values()]
        assert all(np.array_equal(firsts[0], f) for f in firsts[1:])
    stay = data["policies"]["cilqr:0"]
    assert (stay["completion_rate"], stay["collision_rate"], stay["peak_decel_max"] > 0) == (0.0, 0.0, True)
    assert {json.loads(ln)["reason"] for ln in _journal_lines(out, "cilqr:0")[1:]} == {"time limit"}
    # the env-driven ego waits for the crossing vehicle: it never collides and completes every episode
    assert (data["policies"]["rule"]["collision_rate"], data["policies"]["rule"]["completion_rate"]) == (0.0, 1.0)
    md = (out / "results.md").read_text().splitlines()
    assert len(md[:md.index("")]) == 2 + 5  # header, rule, one row per policy
    # then every policy against the better of the two fixed controllers, and the best of them per episode
    best = max(("cilqr:0", "cilqr:4"), key=lambda n: results[n]["avg_return"])
    assert md[8] == f"### Paired against {best} (same episodes)" and len(md[10:md.index("", 10)]) == 2 + 5 + 1

    # the same command again reuses every journaled episode and writes the same tables
    before = (out / "results.json").read_bytes()
    evaluate(lambda cfg: pytest.fail("no episode should run again"), policies, 4, 50, out, progress=False)
    assert (out / "results.json").read_bytes() == before
    with pytest.raises(ConfigError, match="with seed 50, not .* with seed 7; use the same --seed or another --out"):
        evaluate(tiny_env, policies, 4, 7, out, progress=False)
    # nor are the journaled episodes reused for other episodes with the same seeds (another split, scenario)
    with pytest.raises(ConfigError, match="holds episodes of None, not of {'split': 'train'}; use another --out"):
        evaluate(tiny_env, policies, 4, 50, out, progress=False, meta={"split": "train"})
    # a retrained model at the same path is not mistaken for the one journaled
    model_name = names.split(",")[0]
    model = DoubleDQN.load(run / "model.zip", device="cpu")
    with torch.no_grad():
        next(model.q_net.parameters()).add_(1.0)
    model.save(run / "model.zip")
    retrained = make_policies(model_name, env.observation_space, env.action_space, BANK)
    with pytest.raises(ConfigError, match="holds episodes of another 'hctrl:.*model.zip' \\(sha256:"):
        evaluate(tiny_env, retrained, 4, 50, out, progress=False)


class KillEnvAt:
    """A fixed controller that kills its env's process at a given step of a given episode."""

    env_config: dict = {}

    def __init__(self, holder, seed, step):
        self.holder, self.kill_seed, self.kill_step = holder, seed, step

    def reset(self, seed):
        self.seed, self.steps = seed, 0

    def predict(self, obs, info):
        self.steps += 1
        if self.seed == self.kill_seed and self.steps == self.kill_step:
            os.kill(self.holder[-1].pid, signal.SIGKILL)
        return 2


def test_failed_simulations_are_recorded_and_the_run_goes_on(tmp_path):
    holder = []

    def remote(cfg):
        config = {"duration": 30.0, "split": "test", "fail_seeds": [11], **cfg}
        holder.append(SubprocessEnv(functools.partial(make_env, TINY, config)))
        return holder[-1]

    policies = {"cilqr:4": make_policies("cilqr:4", *_spaces(), BANK)["cilqr:4"], "killer": KillEnvAt(holder, 12, 2)}
    out = tmp_path / "eval"
    results = evaluate(remote, policies, 4, 10, out, progress=False)
    recs = [json.loads(ln) for ln in _journal_lines(out, "cilqr:4")[1:]]
    assert [r["failed"] for r in recs] == [False, True, False, False]
    assert recs[1]["reason"] == "simulation error: simulator connection lost at step 3" and recs[1]["steps"] == 2
    killed = [json.loads(ln) for ln in _journal_lines(out, "killer")[1:]]
    assert killed[2]["failed"] and killed[2]["reason"] == "simulation error: environment process died (exit code -9)"
    assert not killed[3]["failed"] and killed[3]["steps"] > 0  # a fresh env took over
    assert results["cilqr:4"]["failed"] == 1 and results["cilqr:4"]["episodes"] == 4
    assert results["killer"]["failures"] == {"simulation error: environment process died (exit code -9)": 1,
                                             "simulation error: simulator connection lost at step 3": 1}
    # one env for both policies (they ask for the same env config), plus a fresh one after each failure
    assert len(holder) == 1 + 3
    assert all(not env._process.is_alive() for env in holder)


def _spaces():
    env = tiny_env({})
    return env.observation_space, env.action_space


def _wait_for_episodes(proc, out, n, timeout=60.0):
    """Until the evaluation ``proc`` writing into ``out`` has journaled ``n`` episodes (or ends, or time is up)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        journals = list((out / "episodes").glob("*.jsonl")) if (out / "episodes").is_dir() else []
        if sum(len(p.read_text().splitlines()) - 1 for p in journals) >= n:
            return
        time.sleep(0.01)


def test_evaluation_killed_half_way_resumes_without_redoing_episodes(tmp_path):
    names, episodes = "cilqr:2,cilqr:4,random", 6
    code = (
        "import sys\n"
        "from hctrl_sumo.agents.env_factory import make_env\n"
        "from hctrl_sumo.agents.policies import make_policies\n"
        "from hctrl_sumo.eval.evaluate import evaluate\n"
        f"mk = lambda cfg: make_env({TINY!r}, {{'duration': 30.0, 'split': 'test', 'step_seconds': 0.01, **cfg}})\n"
        "env = mk({})\n"
        f"pols = make_policies({names!r}, env.observation_space, env.action_space, {BANK!r})\n"
        f"evaluate(mk, pols, {episodes}, 3, sys.argv[1], progress=False)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(TESTS_DIR)}
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", code, str(killed)], env=env, start_new_session=True)
    try:
        _wait_for_episodes(proc, killed, 8)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "evaluation finished before it could be killed"
    assert not any((killed / f).exists() for f in ("results.md", "results.csv", "results.json"))
    finished = {n: {json.loads(ln)["episode"] for ln in _journal_lines(killed, n)[1:] if ln.endswith("}")}
                for n in names.split(",")}
    n_finished = sum(map(len, finished.values()))
    assert 8 <= n_finished < 3 * episodes

    resets = []

    def counting(cfg):
        env = tiny_env(cfg)
        reset = env.reset
        env.reset = lambda **kw: (resets.append(kw["seed"]), reset(**kw))[1]
        return env

    def policies():
        return make_policies(names, *_spaces(), BANK)

    evaluate(counting, policies(), episodes, 3, killed, progress=False)
    assert len(resets) == 3 * episodes - n_finished  # only the unfinished episodes ran
    fresh = tmp_path / "fresh"
    evaluate(tiny_env, policies(), episodes, 3, fresh, progress=False)
    for f in ("results.md", "results.csv", "results.json"):
        assert (killed / f).read_bytes() == (fresh / f).read_bytes()
    for n in names.split(","):
        assert _journal_lines(killed, n) == _journal_lines(fresh, n)


@pytest.mark.parametrize(
    ("policies", "message"),
    [
        ("hctrl:missing/model.zip,random", "hctrl: error: missing/model.zip: model file not found"),
        ("cilqr:3,greedy", "hctrl: error: unknown policy 'greedy' (expected hctrl:PATH, hctrl+MODE:PATH, cilqr:K, cilqr+MODE:K, cilqr:all, fixed:NAME, fixed:K, random or sumo)"),
        ("random,random", "hctrl: error: policy 'random' given twice"),
    ],
)
def test_evaluate_cli_bad_policies_one_line_no_output(tmp_path, capsys, policies, message):
    out = tmp_path / "eval"
    rc = main(["evaluate", "--scenario", "intersection", "--policies", policies, "--episodes", "2", "--out", str(out)])
    err = capsys.readouterr().err
    assert (rc, err) == (2, message + "\n")
    assert not out.exists()


def test_evaluate_cli_unknown_scenario(tmp_path, capsys):
    rc = main(["evaluate", "--scenario", "nowhere", "--policies", "random", "--out", str(tmp_path / "e")])
    assert rc == 2 and capsys.readouterr().err.startswith("hctrl: error: unknown scenario 'nowhere'")
    assert not (tmp_path / "e").exists()


def test_evaluate_cli_on_the_training_split(tmp_path, capsys):
    runs = {}
    for split in ("train", "test"):
        out = tmp_path / split
        rc = main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:9", "--episodes", "1",
                   "--split", split, "--out", str(out), "--json", "--no-progress"])
        printed = json.loads(capsys.readouterr().out)
        assert rc == 0 and printed["split"] == split == json.loads((out / "results.json").read_text())["split"]
        lines = _journal_lines(out, "cilqr:9")
        assert json.loads(lines[0])["episodes_of"]["split"] == split
        runs[split] = json.loads(lines[1])
    # episode 0 of the training recordings is another episode than episode 0 of the test recording
    keys = ("duration", "progress", "episode_return", "min_ttc")
    assert [runs["train"][k] for k in keys] != [runs["test"][k] for k in keys]
    # the test journal is not resumed as training episodes
    rc = main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:9", "--episodes", "1",
               "--split", "train", "--out", str(tmp_path / "test")])
    assert rc == 2 and "holds episodes of {" in capsys.readouterr().err


class Raises:
    """A fixed controller (bank index ``action``) whose ``predict`` raises at a given step of a given episode."""

    env_config: dict = {}

    def __init__(self, seed, step, action=2):
        self.raise_seed, self.raise_step, self.action = seed, step, action

    def reset(self, seed):
        self.seed, self.steps = seed, 0

    def predict(self, obs, info):
        self.steps += 1
        if self.seed == self.raise_seed and self.steps == self.raise_step:
            raise RuntimeError("policy broke")
        return self.action


def _complete_records(out, name):
    lines = _journal_lines(out, name)[1:]
    return [json.loads(ln) for ln in lines]


def _counting_remote(step_seconds):
    """An env factory (one tiny-env process each) that counts the envs alive: (factory, [live], [peak])."""
    live, peak = [0], [0]

    def remote(cfg):
        env = SubprocessEnv(functools.partial(make_env, TINY, {"duration": 30.0, "split": "test",
                                                                "step_seconds": step_seconds, **cfg}))
        close = env.close

        def counted_close():
            live[0] -= 1
            close()

        env.close = counted_close
        live[0] += 1
        peak[0] = max(peak[0], live[0])
        return env

    return remote, live, peak


def _same_outputs(a, b, names):
    for f in ("results.md", "results.csv", "results.json"):
        assert (a / f).read_bytes() == (b / f).read_bytes()
    for n in names:
        assert _journal_lines(a, n) == _journal_lines(b, n)


def test_policies_side_by_side_give_the_same_episodes_journals_and_table(tmp_path):
    remote, live, peak = _counting_remote(0.005)
    names = "cilqr:0,cilqr:2,cilqr:4,random"
    outs = {}
    for jobs in (1, 3):
        peak[0] = 0
        outs[jobs] = tmp_path / f"jobs{jobs}"
        evaluate(remote, make_policies(names, *_spaces(), BANK), 5, 20, outs[jobs], progress=False, jobs=jobs)
        assert peak[0] == jobs  # that many simulators ran at once, never more
        assert live[0] == 0
    _same_outputs(outs[1], outs[3], names.split(","))


def test_one_policys_episodes_are_shared_out_among_the_jobs(tmp_path):
    # random keeps per-episode state (its generator): each worker drives its own copy, re-seeded per episode
    remote, live, peak = _counting_remote(0.005)
    outs = {}
    for jobs in (1, 3):
        peak[0] = 0
        outs[jobs] = tmp_path / f"jobs{jobs}"
        evaluate(remote, make_policies("random", *_spaces(), BANK), 9, 40, outs[jobs], progress=False, jobs=jobs)
        assert peak[0] == jobs and live[0] == 0
    _same_outputs(outs[1], outs[3], ["random"])
    assert [json.loads(ln)["episode"] for ln in _journal_lines(outs[3], "random")[1:]] == list(range(9))


def test_a_policy_that_breaks_stops_the_others_with_no_half_episode_journaled(tmp_path):
    def remote(cfg):
        return SubprocessEnv(functools.partial(make_env, TINY, {"duration": 30.0, "split": "test",
                                                                "step_seconds": 0.01, **cfg}))

    out = tmp_path / "eval"
    # "broken" drives as cilqr:4 does (episodes as long) and breaks in its second episode, so that cilqr:4, run
    # beside it, cannot have finished its six episodes by then, however the two workers are timed
    policies = {"cilqr:4": make_policies("cilqr:4", *_spaces(), BANK)["cilqr:4"], "broken": Raises(11, 3)}
    with pytest.raises(RuntimeError, match="policy broke"):
        evaluate(remote, policies, 6, 10, out, progress=False, jobs=2)
    assert not any((out / f).exists() for f in ("results.md", "results.csv", "results.json"))
    kept = _complete_records(out, "cilqr:4")
    assert len(kept) < 6 and not any(r["failed"] for r in kept)  # stopped early, and only whole episodes kept
    assert [r["episode"] for r in _complete_records(out, "broken")] == [0]
    # the run resumes where each policy stopped and ends as a fresh run does
    fixed = {"cilqr:4": policies["cilqr:4"], "broken": Raises(-1, 0)}
    evaluate(remote, fixed, 6, 10, out, progress=False, jobs=2)
    fresh = tmp_path / "fresh"
    evaluate(remote, fixed, 6, 10, fresh, progress=False, jobs=1)
    for n in fixed:
        assert _journal_lines(out, n) == _journal_lines(fresh, n)


def test_ctrl_c_on_a_parallel_evaluation_keeps_only_finished_episodes(tmp_path):
    names, episodes = "cilqr:2,cilqr:4", 8
    code = (
        "import functools, signal, sys\n"
        "from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env\n"
        "from hctrl_sumo.agents.policies import make_policies\n"
        "from hctrl_sumo.eval.evaluate import evaluate\n"
        "if __name__ == '__main__':\n"
        # as in a terminal, even when this test runs with SIGINT ignored (a background job inherits that)
        "    signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"    cfg = {{'duration': 30.0, 'split': 'test', 'step_seconds': 0.02}}\n"
        f"    mk = lambda o: SubprocessEnv(functools.partial(make_env, {TINY!r}, {{**cfg, **o}}))\n"
        f"    env = make_env({TINY!r}, cfg)\n"
        f"    pols = make_policies({names!r}, env.observation_space, env.action_space, {BANK!r})\n"
        f"    evaluate(mk, pols, {episodes}, 3, sys.argv[1], progress=False, jobs=2)\n"
    )
    script = tmp_path / "run_eval.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": str(TESTS_DIR)}
    out = tmp_path / "eval"
    proc = subprocess.Popen([sys.executable, str(script), str(out)], env=env, start_new_session=True,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_episodes(proc, out, 3)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    assert not any((out / f).exists() for f in ("results.md", "results.csv", "results.json"))
    records = [r for n in names.split(",") for r in _complete_records(out, n)]
    assert 3 <= len(records) < 2 * episodes
    assert not any(r["failed"] for r in records)  # no episode cut short by the interrupt was journaled


def test_ctrl_c_while_the_results_are_written_leaves_all_three_or_none(tmp_path, monkeypatch):
    """A Ctrl-C that lands between two of the result files (a real SIGINT, raised while the first is written)
    takes effect once all three are written: never a results.md beside a missing or older results.json."""
    from hctrl_sumo import fileio

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    written: list[str] = []
    plain = fileio.atomic_write_text

    def ctrl_c_at_the_first(path, text):
        if not written:
            signal.raise_signal(signal.SIGINT)
        plain(path, text)
        written.append(Path(path).name)

    monkeypatch.setattr(fileio, "atomic_write_text", ctrl_c_at_the_first)
    out = tmp_path / "eval"
    try:
        policies = make_policies("cilqr:0,cilqr:4", *_spaces(), BANK)
        with pytest.raises(KeyboardInterrupt):
            evaluate(tiny_env, policies, 2, 0, out, progress=False)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert written == ["results.md", "results.csv", "results.json"]
    assert json.loads((out / "results.json").read_text())["episodes"] == 2
    assert len((out / "results.csv").read_text().splitlines()) == 1 + 2


def test_evaluate_scenario_refuses_a_non_positive_jobs_before_any_output(tmp_path):
    from hctrl_sumo.eval.evaluate import evaluate_scenario

    out = tmp_path / "eval"
    with pytest.raises(ConfigError, match="jobs: expected a positive number of episodes at once, got 0"):
        evaluate_scenario("intersection", None, "cilqr:9", 1, 0, out, progress=False, show=False, jobs=0)
    assert not out.exists()


@pytest.mark.parametrize("width", [80, 120, 300])
def test_printed_table_never_cuts_a_policy_name(width):
    """At 80 columns (a file, a pipe, a small terminal) the names used to be cut to 'hctrl…' and 'cilqr…'."""
    names = ["hctrl:/home/someone/experiments/roundabout/seed-2/model.zip", "cilqr:3", "cilqr:9", "random", "sumo"]
    results = {n: aggregate([_episode(0, completed=True, time_to_complete=9.0), _episode(1, crashed=True)])
               for n in names}
    buf = io.StringIO()
    print_results(results, title="roundabout (2 episodes, seed 0)", console=Console(file=buf, width=width))
    lines = buf.getvalue().splitlines()
    assert "…" not in buf.getvalue() and max(map(len, lines)) <= width
    for name in names:
        assert any(name in line.split("│")[1 if "│" in line else 0].strip().split(" ") for line in lines), name
    shown = {80: "collision 0.50 [0.09, 0.91]", 120: "results.md", 300: "Discounted return (γ = 0.95)"}[width]
    assert shown in buf.getvalue()  # one block per policy; fewer columns; the whole table
    short = {n: results[n] for n in names[1:]}
    buf = io.StringIO()
    print_results(short, console=Console(file=buf, width=width))
    assert "│ cilqr:3 │" in buf.getvalue() and "│ cilqr:9 │" in buf.getvalue()
