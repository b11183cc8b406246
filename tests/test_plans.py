"""The coordinator sees its options: every controller's plan from the current state, in the observation."""

from __future__ import annotations

import math
import os
import time

import gymnasium as gym
import numpy as np
import pytest

import hctrl_sumo.envs  # noqa: F401  (registers the env ids)
from hctrl_sumo.envs.config import load_env_config
from hctrl_sumo.envs.plans import CLEARANCE_SCALE, PLAN_FEATURES, ROAD_SCALE, BankPlans, feasible, plan_features
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.planning.bank import load_bank
from hctrl_sumo.planning.scene import ControlOutput, ReferencePath, Scene
from hctrl_sumo.planning.threads import set_plan_threads, side_by_side

BANK = load_bank("cilqr9")
ROAD = 3.5  # half the width between the road edges [m]


def _scene(obstacles: list[list[float]]) -> Scene:
    xs = np.linspace(-10.0, 120.0, 27)
    return Scene(ego=np.array([0.0, 0.0, 5.0, 0.0]), path=ReferencePath.from_polyline(np.column_stack([xs, 0 * xs])),
                 obstacles=np.array(obstacles, dtype=float).reshape(-1, 6),
                 left_bound=np.column_stack([xs, xs * 0 + ROAD]), right_bound=np.column_stack([xs, xs * 0 - ROAD]))


def _straight(v: float, ok: bool = True) -> ControlOutput:
    """A plan along the x axis at constant speed ``v`` from the origin."""
    t = BANK.dt * np.arange(BANK.horizon + 1)
    plan = np.column_stack([v * t, 0 * t, v + 0 * t, 0 * t])
    return ControlOutput(np.zeros(2), ok, None if ok else "infeasible: obstacle at first step", plan, 0.0,
                         np.zeros((BANK.horizon, 2)))


def test_features_of_hand_made_plans_by_hand():
    # a car standing 20 m ahead in the lane, 4.5 m x 1.8 m: four discs of radius hypot(4.5 / 8, 0.9), the
    # rearmost centred 1.6875 m behind its centre; the ego's circles 1.125 m ahead of and behind its centre,
    # of radius hypot(1.125, 0.9)
    scene = _scene([[20.0, 0.0, 0.0, 0.0, 4.5, 1.8]])
    f = plan_features([_straight(0.0), _straight(9.0), _straight(9.0, ok=False)], scene, BANK)
    assert f.shape == (3, len(PLAN_FEATURES))
    gap0 = 20.0 - 1.6875 - 1.125 - math.hypot(1.125, 0.9) - math.hypot(4.5 / 8, 0.9)  # 14.69 m standing still
    clearance, ttc, road, failed, progress = f.T
    assert clearance[0] == 1.0 and gap0 > CLEARANCE_SCALE  # beyond the scale
    assert ttc[0] == 1.0 and progress[0] == 0.0 and failed[0] == 0.0
    # at 9 m/s the gap closes at the first step k with 0.9 k > gap0: k = 17 of 40
    assert ttc[1] == pytest.approx(17 / 40)
    # and runs through the car: deepest at step 19, its front circle (at 17.1 + 1.125 m) 0.0875 m from the
    # rearmost disc's centre (at 18.3125 m)
    radii = math.hypot(1.125, 0.9) + math.hypot(4.5 / 8, 0.9)
    assert clearance[1] == pytest.approx((0.0875 - radii) / CLEARANCE_SCALE)
    assert progress[1] == pytest.approx(1.0)  # 36 m in 4 s: the fastest controller's reference
    assert road == pytest.approx([(ROAD - 0.9) / ROAD_SCALE] * 3)  # the ego's side 2.6 m from either edge
    assert failed.tolist() == [0.0, 0.0, 1.0]
    near = plan_features([_straight(0.0)], _scene([[10.0, 0.0, 0.0, 0.0, 4.5, 1.8]]), BANK)[0]
    assert near[0] == pytest.approx((10.0 - 1.6875 - 1.125 - math.hypot(1.125, 0.9) - math.hypot(4.5 / 8, 0.9))
                                    / CLEARANCE_SCALE)
    empty = plan_features([_straight(4.0)], _scene([]), BANK)[0]
    assert (empty[0], empty[1]) == (1.0, 1.0)  # nothing to hit


def test_planning_every_member_leaves_the_driven_one_as_acting_would():
    # a car ahead, slower than the ego and closing in: the members' plans differ, and the fast ones' barriers
    # escalate; the driving member changes on the way (a coordinator's switches)
    scenes = [_scene([[14.0 - 0.8 * k, 0.0, 3.0, 0.0, 4.5, 1.8]]) for k in range(8)]
    alone, side_by_side = load_bank("cilqr9"), load_bank("cilqr9")
    plans = BankPlans(side_by_side)
    for k, scene in enumerate(scenes):
        driven = (8, 8, 3, 3, 8, 8, 1, 1)[k]
        expected = alone.act(driven, scene)
        if k % 2 == 0:  # every member plans first (a coordinator step), the chosen one's plan drives
            features = plans.plan(scene)
            assert features.shape == (9, 5) and len(set(features[:, 4].round(3))) > 3  # slower plans cover less
        out = plans.act(driven, scene)
        assert np.array_equal(out.action, expected.action) and np.array_equal(out.plan, expected.plan)


def test_plans_key_is_checked_like_the_other_observation_features(tmp_path):
    good = tmp_path / "plans.toml"
    good.write_text("[observation]\nplans = true\n")
    assert load_env_config(good) == {"observation": {"plans": True}}
    bad = tmp_path / "bad.toml"
    bad.write_text("[observation]\nplans = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: config.observation.plans: expected true or false, got 1"):
        load_env_config(bad)


@pytest.mark.slow
def test_fixed_controller_drives_the_same_with_plans_observed():
    """A fixed controller's episode is the same bit for bit whether or not every member plans beside it; the
    observation grows by five numbers per controller."""
    runs, masks = {}, []
    for plans, mask in ((False, "none"), (True, "none"), (False, "plan")):
        env = gym.make("hctrl/Intersection-v0", config={"split": "train", "duration": 6.0,
                                                          "observation": {"plans": plans}, "action": {"mask": mask}})
        try:
            obs, info = env.reset(seed=4)
            observations, infos = [obs], []
            done = False
            while not done:
                obs, reward, terminated, truncated, info = env.step(8)
                observations.append(obs)
                infos.append((reward, info["substeps"]))
                if mask != "none":
                    masks.append((info["action_mask"], env.unwrapped.action_masks()))
                done = terminated or truncated
            runs[plans, mask] = (observations, infos, env.observation_space.shape[0])
        finally:
            env.close()
    (obs_off, infos_off, n_off), (obs_on, infos_on, n_on) = runs[False, "none"], runs[True, "none"]
    # the action mask alone: every member plans, the observation and the episode stay the paper's
    obs_mask, infos_mask, n_mask = runs[False, "plan"]
    assert n_mask == n_off and all(np.array_equal(a, b) for a, b in zip(obs_off, obs_mask))
    assert [r for r, _ in infos_mask] == [r for r, _ in infos_off]
    assert len(masks) == 6 and all(m.shape == (9,) and m.dtype == bool and np.array_equal(m, n) for m, n in masks)
    assert n_on == n_off + 9 * len(PLAN_FEATURES)
    assert len(infos_on) == len(infos_off) == 6
    for (r_off, s_off), (r_on, s_on) in zip(infos_off, infos_on):
        assert r_off == r_on and all(np.array_equal(s_off[k], s_on[k]) for k in s_off)
    for a, b in zip(obs_off, obs_on):
        assert np.array_equal(a, b[:n_off])  # the paper's observation, then the plans
        features = b[n_off:].reshape(9, len(PLAN_FEATURES))
        assert np.all(np.isfinite(features)) and np.all(np.abs(features) <= 1.5)


def test_masks_rule_out_failing_and_colliding_plans_and_never_every_controller():
    scene = _scene([[20.0, 0.0, 0.0, 0.0, 4.5, 1.8]])  # a car standing 20 m ahead
    # members: standing still, 9 m/s into the car (its gap closes at step 17 of 40), and a plan that fails
    f = plan_features([_straight(0.0), _straight(9.0), _straight(9.0, ok=False)], scene, BANK)
    assert feasible(f, "none").tolist() == [True, True, True]
    assert feasible(f, "failure").tolist() == [True, True, False]
    assert feasible(f, "plan").tolist() == [True, False, False]
    # every plan runs into the car: the plan mask leaves what the failure mask leaves
    into = plan_features([_straight(9.0), _straight(8.0), _straight(9.0, ok=False)], scene, BANK)
    assert feasible(into, "plan").tolist() == [True, True, False]
    # every plan fails: nothing is ruled out (the coordinator still chooses; the env ends the episode)
    failing = plan_features([_straight(0.0, ok=False), _straight(9.0, ok=False)], scene, BANK)
    assert feasible(failing, "plan").tolist() == feasible(failing, "failure").tolist() == [True, True]
    # a plan beyond the road edge (the ego 3 m to the left of a 3.5 m half-width road) is ruled out by the plan mask
    off = _straight(4.0)
    off.plan[:, 1] = 3.0
    assert feasible(plan_features([off, _straight(4.0)], _scene([]), BANK), "plan").tolist() == [False, True]
    with pytest.raises(ValueError, match="unknown action mask 'safe'"):
        feasible(f, "safe")


def test_mask_key_is_checked(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[action]\nmask = "safe"\n')
    with pytest.raises(ConfigError, match=r"bad.toml: config.action.mask: expected one of none, failure, plan, "
                                          r"got 'safe'"):
        load_env_config(bad)


def test_a_guarded_controller_keeps_to_its_own_while_the_mask_leaves_it():
    """``cilqr+plan:8`` in the env its name configures: at every coordinator step controller 8 where the env's mask
    leaves it, else one the mask leaves; its env config is the one that makes the env plan and mask."""
    from hctrl_sumo.agents.policies import make_policies

    config = {"split": "train", "duration": 6.0}
    probe = gym.make("hctrl/Intersection-v0", config=config)
    index = {v: k for k, v in enumerate(BANK.spec.v_refs)}
    (policy,) = make_policies("cilqr+plan:8", probe.observation_space, probe.action_space, index).values()
    probe.close()
    env = gym.make("hctrl/Intersection-v0", config={**config, **policy.env_config})
    try:
        obs, info = env.reset(seed=4)
        chosen, done = [], False
        while not done:
            action = policy.predict(obs, info)
            mask = info["action_mask"]
            assert mask[action] and (action == index[8.0] or not mask[index[8.0]])
            chosen.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    finally:
        env.close()
    assert len(chosen) == 6


def _same_output(a: ControlOutput, b: ControlOutput) -> bool:
    return (a.ok == b.ok and a.failure == b.failure and a.iterations == b.iterations
            and np.array_equal(a.action, b.action) and np.array_equal(a.plan, b.plan)
            and np.array_equal(a.controls, b.controls) and (a.cost == b.cost or math.isnan(a.cost) and math.isnan(b.cost)))


@pytest.fixture
def plan_threads_restored():
    yield set_plan_threads
    set_plan_threads(None)


@pytest.mark.parametrize("scenario,threads", [("Roundabout", 2), ("Intersection", 3), ("Roundabout", 1)])
def test_the_bank_planned_in_one_call_answers_as_its_members_one_by_one(scenario, threads, plan_threads_restored):
    # the states of real episodes, the ego driven by changing controllers: at every coordinator step the bank's
    # one-call plans (the members split over 1, 2 or 3 threads side by side) and the members' own plans, each
    # from the same memories, are the same to the last bit, and leave every member the same memory
    plan_threads_restored(threads)
    env = gym.make(f"hctrl/{scenario}-v0", config={"duration": 12.0}).unwrapped
    bank = env.bank
    rng = np.random.default_rng(0)
    scenes = []
    original = type(bank).act

    def watching(self, index, scene):
        scenes.append(scene)
        return original(self, index, scene)

    bank.act = watching.__get__(bank)
    compared = 0
    try:
        for seed in range(3):
            env.reset(seed=seed)
            done = False
            while not done:
                scenes.clear()
                _, _, terminated, truncated, _ = env.step(int(rng.integers(len(bank))))
                done = terminated or truncated
                for scene in scenes[:3]:  # the first sub-steps of this coordinator step
                    before = [m.memory() for m in bank]
                    together = bank.plan_all(scene)
                    after = [m.memory() for m in bank]
                    for m, mem in zip(bank, before):
                        m.recall(mem)
                    alone = [bank.plan(k, scene) for k in range(len(bank))]
                    alone_after = [m.memory() for m in bank]
                    for m, mem in zip(bank, before):
                        m.recall(mem)
                    assert all(_same_output(a, b) for a, b in zip(together, alone))
                    for (c1, u1, s1), (c2, u2, s2) in zip(after, alone_after):
                        assert (c1 is None) == (c2 is None) and (c1 is None or np.array_equal(c1, c2))
                        assert np.array_equal(u1, u2) and np.array_equal(s1, s2)
                    compared += 1
    finally:
        env.close()
    assert compared > 30


def test_compiled_plan_geometry_equals_the_brute_force_numpy_one_on_generated_scenes():
    # wavy road edges, scattered discs and plans that wander: every pruned search gives the brute-force answer
    from hctrl_sumo.envs.plans import _plan_geometry
    from hctrl_sumo.planning.problem import ego_circles, polyline_signed_distance

    rng = np.random.default_rng(7)
    vehicle = BANK.vehicle
    for _ in range(60):
        n_plans, steps, n_discs = int(rng.integers(1, 6)), int(rng.integers(2, 30)), int(rng.integers(0, 12))
        xs = np.sort(rng.uniform(-30.0, 80.0, int(rng.integers(2, 40))))
        wave = np.cumsum(rng.normal(0.0, 0.4, len(xs)))
        left = np.column_stack([xs, ROAD + wave])
        right = np.column_stack([xs, -ROAD + wave + rng.normal(0.0, 0.2, len(xs))])
        start = np.array([0.0, 0.0, 5.0, 0.0])
        plans = np.empty((n_plans, steps + 1, 4))
        for m in range(n_plans):
            heading = np.cumsum(rng.normal(0.0, 0.15, steps + 1))
            step = rng.uniform(0.0, 1.2, steps + 1)
            plans[m, :, 0] = np.cumsum(step * np.cos(heading)) - step[0] * np.cos(heading[0])
            plans[m, :, 1] = np.cumsum(step * np.sin(heading)) - step[0] * np.sin(heading[0])
            plans[m, :, 2], plans[m, :, 3] = 5.0, heading
        plans[:, 0] = start
        centres = rng.uniform([-10.0, -6.0], [60.0, 6.0], (n_discs, 1, 2)) + np.cumsum(
            rng.normal(0.0, 0.5, (n_discs, steps + 1, 2)), axis=1)
        radii = rng.uniform(0.5, 1.5, n_discs)
        path = ReferencePath.from_polyline(np.column_stack([xs, wave]))
        clearance, closed_at, margin, covered = _plan_geometry(
            np.ascontiguousarray(plans), vehicle.circle_offset, vehicle.circle_radius, 0.5 * vehicle.width,
            np.ascontiguousarray(centres), radii, left, right, ROAD_SCALE, path.xy, path.s)
        circles = ego_circles(plans[:, 1:].reshape(-1, 4), vehicle.circle_offset).reshape(n_plans, steps, 2, 2)
        if n_discs:
            at = centres[:, 1:].transpose(1, 0, 2)[None, :, None]  # (1, H, 1, D, 2)
            d = np.sqrt(((circles[:, :, :, None, :] - at) ** 2).sum(axis=-1))
            gap = (d - vehicle.circle_radius - radii).min(axis=(2, 3))
        else:
            gap = np.full((n_plans, steps), np.inf)
        assert np.array_equal(clearance, gap.min(axis=1))
        closed = gap < 0.0
        assert np.array_equal(closed_at, np.where(closed.any(axis=1), closed.argmax(axis=1) + 1, 0))
        want = np.full(n_plans, ROAD_SCALE)
        for bound, side in ((left, -1.0), (right, 1.0)):
            sd = polyline_signed_distance(circles.reshape(-1, 2), bound, side).reshape(n_plans, -1)
            want = np.minimum(want, sd.min(axis=1) - 0.5 * vehicle.width)
        assert np.allclose(margin, want, rtol=0.0, atol=1e-12)
        begin = path.project(plans[0, 0, :2])[0]
        assert np.allclose(covered, [path.project(p[-1, :2])[0] - begin for p in plans], rtol=0.0, atol=1e-9)


def test_plan_threads_refuse_what_is_not_a_count_and_slices_cover_every_member_once(plan_threads_restored):
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="plan threads"):
            set_plan_threads(bad)
    for threads in (1, 2, 4):
        plan_threads_restored(threads)
        for n in (1, 2, 5, 9):
            seen: list[int] = []
            side_by_side(lambda which: seen.extend(which.tolist()), n)
            assert sorted(seen) == list(range(n))


def test_an_error_in_a_helper_slice_reaches_the_caller_after_every_slice_is_done(plan_threads_restored):
    plan_threads_restored(3)
    done: list[int] = []

    def solve(which):
        if 1 in which.tolist():
            raise RuntimeError("slice of member 1")
        time.sleep(0.05)
        done.extend(which.tolist())

    with pytest.raises(RuntimeError, match="member 1"):
        side_by_side(solve, 6)
    assert sorted(done) == [0, 2, 3, 5]


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_plans_side_by_side_on_threads_of_its_own(plan_threads_restored):
    # the parent's helper threads do not exist in a child forked after they started: the child's slices still run
    plan_threads_restored(2)
    side_by_side(lambda which: None, 4)  # the parent's helpers are up
    pid = os.fork()
    if pid == 0:  # pragma: no cover (the child)
        seen: list[int] = []
        side_by_side(lambda which: seen.extend(which.tolist()), 4)
        os._exit(0 if sorted(seen) == [0, 1, 2, 3] else 1)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0
            return
        time.sleep(0.05)
    os.kill(pid, 9)
    pytest.fail("the forked child hung on its slices")


def test_an_env_process_plans_on_the_threads_it_is_given_and_env_processes_share_the_cpus(tmp_path):
    # an env in a child process plans on the threads its parent gives it (by default one per CPU it may use);
    # n env processes side by side (training's n_envs, an evaluation's workers) get a share of the CPUs each
    import functools

    from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env
    from hctrl_sumo.agents.train import _vec_env
    from hctrl_sumo.planning.threads import cpu_share, process_cpus

    build = functools.partial(make_env, "tiny_env:Crossing-v0", {})
    for given in (1, 3, None):
        env = SubprocessEnv(build, plan_threads=given)
        try:
            assert env.call(lambda e: e.unwrapped.plan_threads) == (process_cpus() if given is None else given)
        finally:
            env.close()
    assert [cpu_share(n) for n in (1, process_cpus(), 4 * process_cpus())] == [process_cpus(), 1, 1]
    venv = _vec_env([("tiny_env:Crossing-v0", {})], 2, tmp_path / "monitor" / "run")
    try:
        assert venv.get_attr("plan_threads") == [cpu_share(2)] * 2
    finally:
        venv.close()
