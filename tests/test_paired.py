"""Paired comparison of policies on the same episodes: known answers on hand-made records, the tables, the CLI."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.agents.env_factory import make_env
from hctrl_sumo.agents.policies import make_policies
from hctrl_sumo.cli import main
from hctrl_sumo.errors import PolicyError
from hctrl_sumo.eval.evaluate import evaluate
from hctrl_sumo.eval.journal import journal_path
from hctrl_sumo.eval.metrics import EpisodeMetrics, aggregate, failed_episode
from hctrl_sumo.eval.paired import (ORACLE_NAME, bootstrap_interval, default_reference, paired_comparison,
                                    paired_row)
from hctrl_sumo.eval.table import write_results

TINY = "tiny_env:Crossing-v0"
BANK = {0.0: 0, 2.0: 1, 4.0: 2}


def tiny_env(overrides):
    return make_env(TINY, {"duration": 30.0, "split": "test", **overrides})


def _spaces():
    env = tiny_env({})
    return env.observation_space, env.action_space


def _runs(returns: list[float | None]) -> list[EpisodeMetrics]:
    """Episode records with these returns (``None``: the simulator failed that episode)."""
    return [failed_episode(i, i, "simulation error: gone") if r is None else
            EpisodeMetrics(episode=i, seed=i, reason="completed", episode_return=float(r), steps=3)
            for i, r in enumerate(returns)]


def test_paired_row_by_hand():
    row = paired_row([3.0, 1.0, 2.0, 5.0], [1.0, 1.0, 3.0, 2.0])  # differences 2, 0, -1, 3
    assert row["mean_diff"] == 1.0 and row["episodes"] == 4
    assert (row["better"], row["worse"], row["tied"]) == (2, 1, 1)
    assert -1.0 <= row["ci_low"] < 1.0 < row["ci_high"] <= 3.0
    same = paired_row([2.5, 2.5], [1.5, 1.5])  # every resample has the same mean
    assert (same["ci_low"], same["ci_high"]) == (1.0, 1.0)
    empty = paired_row([], [])
    assert empty["episodes"] == 0 and math.isnan(empty["mean_diff"]) and math.isnan(empty["ci_low"])


def test_bootstrap_interval_is_seeded_and_matches_the_normal_interval_on_many_episodes():
    diffs = np.random.default_rng(3).normal(0.5, 2.0, size=400)
    low, high = bootstrap_interval(diffs)
    assert (low, high) == bootstrap_interval(diffs)  # the same episodes, the same interval, bit for bit
    half = 1.959964 * diffs.std() / math.sqrt(diffs.size)
    assert low == pytest.approx(diffs.mean() - half, abs=0.03)
    assert high == pytest.approx(diffs.mean() + half, abs=0.03)
    assert bootstrap_interval(diffs, seed=1) != (low, high)


def test_pairing_keeps_episodes_together():
    # returns that vary a lot between episodes but differ by +1 in each: a paired interval of exactly 1, where
    # two unpaired means side by side would overlap widely
    ref = [0.0, 10.0, -5.0, 20.0, 3.0]
    out = paired_comparison({"a": _runs([r + 1.0 for r in ref]), "ref": _runs(ref)}, "ref")
    assert out["reference"] == "ref" and out["oracle"] is None
    a = out["policies"]["a"]
    assert (a["mean_diff"], a["ci_low"], a["ci_high"], a["better"], a["worse"], a["tied"]) == (1.0, 1.0, 1.0, 5, 0, 0)
    itself = out["policies"]["ref"]
    assert (itself["mean_diff"], itself["ci_low"], itself["ci_high"], itself["tied"]) == (0.0, 0.0, 0.0, 5)


def test_failed_episodes_leave_the_pair_and_the_oracle_takes_the_best_per_episode():
    episodes = {
        "hctrl:m.zip": _runs([5.0, None, 1.0, 4.0]),
        "cilqr:3": _runs([2.0, 1.0, 6.0, 0.0]),
        "cilqr:9": _runs([4.0, 3.0, 2.0, None]),
    }
    results = {n: aggregate(r) for n, r in episodes.items()}
    assert default_reference(results) == "cilqr:9"  # 3.00 against cilqr:3's 2.25
    out = paired_comparison(episodes, "cilqr:9")
    h = out["policies"]["hctrl:m.zip"]  # episodes 0 and 2: +1, -1
    assert (h["episodes"], h["mean_diff"], h["better"], h["worse"]) == (2, 0.0, 1, 1)
    c3 = out["policies"]["cilqr:3"]  # episodes 0, 1, 2: -2, -2, +4
    assert (c3["episodes"], c3["mean_diff"], c3["better"], c3["worse"]) == (3, 0.0, 1, 2)
    oracle = out["oracle"]  # best of cilqr:3 and cilqr:9 on episodes 0-2: 4, 3, 6 against 4, 3, 2
    assert (oracle["episodes"], oracle["mean_diff"], oracle["better"], oracle["tied"]) == (3, 4.0 / 3.0, 1, 2)
    assert default_reference({"hctrl:m.zip": results["hctrl:m.zip"], "random": results["cilqr:3"]}) is None


def test_results_files_carry_the_paired_table(tmp_path):
    episodes = {"hctrl:m.zip": _runs([3.0, 1.0, 2.0, 5.0]), "cilqr:8": _runs([1.0, 1.0, 1.0, 1.0]),
                "cilqr:9": _runs([1.0, 1.0, 3.0, 2.0])}
    results = {n: aggregate(r) for n, r in episodes.items()}
    paired = paired_comparison(episodes, "cilqr:9")
    write_results(results, tmp_path, meta={"episodes": 4, "seed": 0}, paired=paired)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["paired"]["reference"] == "cilqr:9"
    assert data["paired"]["policies"]["hctrl:m.zip"]["mean_diff"] == 1.0
    assert data["paired"]["oracle"]["mean_diff"] == 0.0  # cilqr:9 is at least cilqr:8 in every episode
    rows = {r["policy"]: r for r in csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text()))}
    assert rows["hctrl:m.zip"]["paired_reference"] == "cilqr:9"
    assert (float(rows["hctrl:m.zip"]["return_diff"]), rows["hctrl:m.zip"]["better"]) == (1.0, "2")
    assert float(rows["cilqr:8"]["return_diff"]) == -0.75 and rows["cilqr:9"]["tied"] == "4"
    md = (tmp_path / "results.md").read_text()
    assert "### Paired against cilqr:9 (same episodes)" in md
    low, high = paired["policies"]["hctrl:m.zip"]["ci_low"], paired["policies"]["hctrl:m.zip"]["ci_high"]
    assert f"| hctrl:m.zip | 1.00 [{low:.2f}, {high:.2f}] | 2 / 1 / 1 | 4 |" in md
    assert f"| {ORACLE_NAME} | 0.00 [0.00, 0.00] | 0 / 0 / 4 | 4 |" in md
    # without a reference the files are as they were
    write_results(results, tmp_path / "plain", meta={"episodes": 4, "seed": 0})
    assert "paired" not in json.loads((tmp_path / "plain" / "results.json").read_text())
    assert "Paired" not in (tmp_path / "plain" / "results.md").read_text()


def test_evaluate_compares_with_the_best_fixed_controller_or_the_reference_given(tmp_path):
    names = "cilqr:all,random"
    policies = make_policies(names, *_spaces(), BANK)
    assert list(policies) == ["cilqr:0", "cilqr:2", "cilqr:4", "random"]
    results = evaluate(tiny_env, policies, 6, 30, tmp_path / "a", progress=False)
    data = json.loads((tmp_path / "a" / "results.json").read_text())
    best = max(("cilqr:0", "cilqr:2", "cilqr:4"), key=lambda n: results[n]["avg_return"])
    assert data["paired"]["reference"] == best
    for name, row in data["paired"]["policies"].items():
        assert row["mean_diff"] == pytest.approx(results[name]["avg_return"] - results[best]["avg_return"])
        assert row["better"] + row["worse"] + row["tied"] == 6
    evaluate(tiny_env, policies, 6, 30, tmp_path / "a", progress=False, reference="random")  # journals reused
    assert json.loads((tmp_path / "a" / "results.json").read_text())["paired"]["reference"] == "random"
    with pytest.raises(PolicyError, match=r"reference 'cilqr:7' is not one of the policies evaluated \(cilqr:0, "):
        evaluate(tiny_env, policies, 6, 30, tmp_path / "b", progress=False, reference="cilqr:7")
    assert not (tmp_path / "b").exists()


def test_evaluate_cli_bank_against_a_reference_on_real_episodes(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:8,cilqr:9,random", "--episodes", "2",
               "--reference", "cilqr:9", "--out", str(out), "--json", "--no-progress", "--jobs", "2"])
    printed = json.loads(capsys.readouterr().out)
    assert rc == 0 and printed == json.loads((out / "results.json").read_text())
    paired = printed["paired"]
    assert paired["reference"] == "cilqr:9" and set(paired["policies"]) == {"cilqr:8", "cilqr:9", "random"}
    for name, row in paired["policies"].items():
        assert row["episodes"] == 2 and row["better"] + row["worse"] + row["tied"] == 2
        assert row["mean_diff"] == pytest.approx(printed["policies"][name]["avg_return"]
                                                 - printed["policies"]["cilqr:9"]["avg_return"])
        assert row["ci_low"] <= row["mean_diff"] <= row["ci_high"]
    assert paired["policies"]["cilqr:9"]["tied"] == 2
    rc = main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:9,random", "--reference", "sumo",
               "--out", str(tmp_path / "bad")])
    assert rc == 2 and capsys.readouterr().err == (
        "hctrl: error: reference 'sumo' is not one of the policies evaluated (cilqr:9, random)\n")
    assert not (tmp_path / "bad").exists()


# ---- what training maximises, and the time to complete ----

OLD_CSV_COLUMNS = [
    "policy", "episodes", "failed", "avg_return", "std_return", "collision_rate", "collision_ci_low",
    "collision_ci_high", "completion_rate", "completion_ci_low", "completion_ci_high", "mean_time_to_complete",
    "min_ttc_median", "min_ttc_min", "peak_decel_mean", "peak_decel_max", "rms_jerk_mean", "paired_reference",
    "return_diff", "return_diff_ci_low", "return_diff_ci_high", "better", "worse", "tied", "paired_episodes",
]
"""The columns ``results.csv`` had before the discounted return and the paired time to complete: kept, in order."""


def _done(i: int, rewards: list[float], completed: bool) -> EpisodeMetrics:
    """An episode of ``len(rewards)`` one-second steps, completed half-way through its last one, or a collision."""
    duration = len(rewards) - 0.5
    return EpisodeMetrics(episode=i, seed=i, reason="completed" if completed else "collision",
                          episode_return=float(sum(rewards)), steps=len(rewards), crashed=not completed,
                          completed=completed, duration=duration, time_to_complete=duration if completed else None,
                          progress=1.0 if completed else 0.3, rewards=tuple(float(r) for r in rewards))


def _write_journal(out, name: str, records: list[EpisodeMetrics], keep_rewards: bool = True) -> None:
    lines = [json.dumps({"policy": name, "seed": 0, "identity": None, "episodes_of": None})]
    for record in records:
        data = record.to_json()
        if not keep_rewards:  # a record as journaled before the per-step rewards were kept
            del data["rewards"]
        lines.append(json.dumps(data))
    path = journal_path(out, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


def test_a_policy_that_completes_as_safely_and_sooner_is_seen_in_the_discounted_return_and_the_time(tmp_path):
    # both collect 15 (progress 10, completion 5) in episodes 0 and 2: the same return; the fast one in 3 steps
    # (2.5 s), the slow one in 5 (4.5 s); in episode 1 the fast one collides
    fast, slow = [3.0, 3.0, 9.0], [2.0, 2.0, 2.0, 2.0, 7.0]
    out = tmp_path / "eval"
    _write_journal(out, "cilqr:9", [_done(0, fast, True), _done(1, [3.0, -20.0], False), _done(2, fast, True)])
    _write_journal(out, "cilqr:3", [_done(i, slow, True) for i in range(3)])
    _write_journal(out, "cilqr:6", [_done(i, slow, True) for i in range(3)], keep_rewards=False)
    policies = make_policies("cilqr:9,cilqr:3,cilqr:6", *_spaces(), {9.0: 0, 3.0: 1, 6.0: 2})
    evaluate(lambda cfg: pytest.fail("every episode is journaled"), policies, 3, 0, out, progress=False,
             reference="cilqr:3")

    data = json.loads((out / "results.json").read_text())
    g = 0.95  # no model evaluated: the default run spec's gamma
    d_fast = 3.0 + 3.0 * g + 9.0 * g**2
    d_slow = 2.0 + 2.0 * g + 2.0 * g**2 + 2.0 * g**3 + 7.0 * g**4
    d_crash = 3.0 - 20.0 * g
    fast_row = data["policies"]["cilqr:9"]
    assert (fast_row["gamma"], fast_row["discounted_missing"]) == (g, 0)
    assert fast_row["avg_discounted_return"] == pytest.approx((2 * d_fast + d_crash) / 3)
    assert data["policies"]["cilqr:3"]["avg_discounted_return"] == pytest.approx(d_slow)
    paired = data["paired"]["policies"]["cilqr:9"]
    assert (paired["mean_diff"], paired["better"], paired["worse"], paired["tied"]) == (-32.0 / 3, 0, 1, 2)
    disc = paired["discounted_return"]
    assert disc["gamma"] == g and (disc["episodes"], disc["better"], disc["worse"], disc["missing"]) == (3, 2, 1, 0)
    assert disc["mean_diff"] == pytest.approx((2 * (d_fast - d_slow) + d_crash - d_slow) / 3)
    assert disc["ci_low"] <= disc["mean_diff"] <= disc["ci_high"]
    time = paired["time_to_complete"]  # on the two episodes both completed: 2 s sooner in each
    assert (time["mean_diff"], time["ci_low"], time["ci_high"]) == (-2.0, -2.0, -2.0)
    assert (time["episodes"], time["sooner"], time["later"], time["policy_only"], time["reference_only"]) == (
        2, 2, 0, 0, 1)
    # journaled without per-step rewards: no discounted return is made up, and the table says so
    old = data["policies"]["cilqr:6"]
    assert old["avg_discounted_return"] is None and old["discounted_missing"] == 3 and old["avg_return"] == 15.0
    old_paired = data["paired"]["policies"]["cilqr:6"]
    assert old_paired["discounted_return"]["episodes"] == 0 and old_paired["discounted_return"]["missing"] == 3
    assert old_paired["discounted_return"]["mean_diff"] is None
    assert old_paired["time_to_complete"]["episodes"] == 3 and old_paired["time_to_complete"]["tied"] == 3
    # the oracle: per episode the highest discounted return and the shortest completion among the fixed ones
    oracle = data["paired"]["oracle"]
    assert oracle["discounted_return"]["missing"] == 3  # one of them (cilqr:6) has no per-step rewards
    assert (oracle["time_to_complete"]["mean_diff"], oracle["time_to_complete"]["episodes"]) == (-4.0 / 3, 3)

    with (out / "results.csv").open() as fh:
        header, *rows = list(csv.reader(fh))
    assert header[:len(OLD_CSV_COLUMNS)] == OLD_CSV_COLUMNS
    row = dict(zip(header, rows[0]))
    assert (row["policy"], float(row["gamma"]), float(row["time_diff"]), row["sooner"], row["both_completed"],
            row["completed_reference_only"]) == ("cilqr:9", g, -2.0, "2", "2", "1")
    assert float(row["discounted_return_diff"]) == pytest.approx(disc["mean_diff"])
    md = (out / "results.md").read_text()
    assert "| Discounted return (γ = 0.95) − reference [95% CI] |" in md
    dl, dh = f"{disc['ci_low']:.2f}", f"{disc['ci_high']:.2f}"
    assert (f"| cilqr:9 | -10.67 [{paired['ci_low']:.2f}, {paired['ci_high']:.2f}] | 0 / 1 / 2 | 3 | "
            f"{disc['mean_diff']:.2f} [{dl}, {dh}] | 2 / 1 / 0 | -2.00 [-2.00, -2.00] | 2 / 0 / 0 | 2 (0 / 1) |") in md
    assert "| cilqr:6 | 0.00 [0.00, 0.00] | 0 / 0 / 3 | 3 | - [-, -] | 0 / 0 / 0 |" in md
    assert "Not derivable (episodes journaled without their per-step rewards, shown as -): cilqr:6 (3 of 3)" in md


def test_evaluate_cli_reports_the_models_discounted_return_and_time_to_complete(tmp_path, capsys):
    out, model = tmp_path / "eval", Path(__file__).resolve().parents[1] / "models" / "roundabout" / "model.zip"
    rc = main(["evaluate", "--scenario", "roundabout", "--policies", f"hctrl:{model},cilqr:4,cilqr:9",
               "--episodes", "2", "--seed", "3", "--reference", "cilqr:9", "--out", str(out), "--json",
               "--no-progress", "--jobs", "2"])
    printed = json.loads(capsys.readouterr().out)
    assert rc == 0
    records = {}
    for name in printed["policies"]:
        lines = journal_path(out, name).read_text().splitlines()[1:]
        records[name] = [EpisodeMetrics.from_json(json.loads(line)) for line in lines]
    gamma = 0.9  # models/roundabout/run.toml's, saved in the model
    assert {row["gamma"] for row in printed["policies"].values()} == {gamma}
    ref = records["cilqr:9"]
    for name, row in printed["paired"]["policies"].items():
        mine = records[name]
        assert all(len(e.rewards) == e.steps and sum(e.rewards) == pytest.approx(e.episode_return) for e in mine)
        disc = row["discounted_return"]
        want = np.mean([sum(r * gamma**k for k, r in enumerate(e.rewards))
                        - sum(r * gamma**k for k, r in enumerate(b.rewards)) for e, b in zip(mine, ref)])
        assert (disc["gamma"], disc["episodes"]) == (gamma, 2) and disc["mean_diff"] == pytest.approx(want)
        time = row["time_to_complete"]
        both = [(e, b) for e, b in zip(mine, ref) if e.completed and b.completed]
        assert time["episodes"] == len(both)
        assert time["policy_only"] == sum(e.completed and not b.completed for e, b in zip(mine, ref))
        if both:
            assert time["mean_diff"] == pytest.approx(np.mean([e.time_to_complete - b.time_to_complete
                                                               for e, b in both]))
    assert sum(row["time_to_complete"]["episodes"] for row in printed["paired"]["policies"].values()) > 2
    assert "Discounted return (γ = 0.9) − reference [95% CI]" in (out / "results.md").read_text()
