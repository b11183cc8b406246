"""CILQR and the controller bank: agreement with IPOPT, closed-loop behaviour, and bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.errors import SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning.bank import ControllerBank, load_bank, load_spec_file, make_controller
from hctrl_sumo.planning.benchmark import KINDS, Comparison, compare, make_world
from hctrl_sumo.planning.mpc_ipopt import IpoptSolver
from hctrl_sumo.planning.scene import ReferencePath, Scene
from hctrl_sumo.vehicle.bicycle import step

BANK_FILE = CONTROLLERS_DIR / "cilqr9.toml"


@pytest.fixture(scope="module")
def bank() -> ControllerBank:
    return load_bank(BANK_FILE)


def _boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two oriented boxes (x, y, heading, length, width)."""
    def corners(x: np.ndarray) -> np.ndarray:
        c, s = math.cos(x[2]), math.sin(x[2])
        half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [x[3] / 2, x[4] / 2]
        return x[:2] + half @ np.array([[c, s], [-s, c]])

    ca, cb = corners(a), corners(b)
    for h in (a[2], b[2]):
        for axis in (np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])):
            pa, pb = ca @ axis, cb @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _arc_path(radius: float, length: float) -> ReferencePath:
    th = np.linspace(0.0, length / radius, int(length / 0.5) + 1)
    return ReferencePath.from_polyline(np.column_stack([radius * np.sin(th), radius * (1 - np.cos(th))]))


def test_bank_has_the_papers_nine_controllers(bank: ControllerBank) -> None:
    assert len(bank) == 9
    assert [c.v_ref for c in bank] == [0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    assert bank.names[3] == "cilqr:4"
    assert bank.dt == 0.1 and bank.horizon == 40
    assert bank.vehicle.wheelbase == pytest.approx(2.7)
    # a stop from 9 m/s at full braking fits into the horizon
    assert 9.0 / bank.vehicle.brake_max < bank.horizon * bank.dt


def test_cilqr_matches_ipopt_on_seeded_scenes_without_breaking_constraints() -> None:
    spec = load_spec_file(BANK_FILE)
    ipopt = IpoptSolver()
    result = Comparison()
    for seed in range(20):
        rng = np.random.default_rng(seed)
        controller = make_controller(spec, float(rng.choice(spec.v_refs)))
        compare(make_world(KINDS[seed % 4], seed), controller, ipopt, steps=4, compare_at=(3,), comparison=result)
    assert result.violations == 0, f"largest constraint value {result.max_violation}"
    assert result.controller_failures == 0
    assert len(result.cost_ratio) >= 18, f"IPOPT failed on {result.ipopt_failures} scenes"
    assert np.median(result.cost_ratio) <= 1.05
    assert np.median(result.cost_ratio) >= 0.95  # same problem: CILQR cannot be much better than IPOPT's optimum


def _drive(bank: ControllerBank, index: int, scene_at, ego: np.ndarray, seconds: float):
    bank.reset()
    states, actions, outs = [ego], [], []
    for _ in range(int(round(seconds / bank.dt))):
        out = bank.act(index, scene_at(states[-1]))
        outs.append(out)
        actions.append(out.action)
        states.append(step(states[-1], out.action, bank.vehicle, bank.dt))
    return np.array(states), np.array(actions), outs


def test_v_ref_zero_stops_the_car_within_the_limits(bank: ControllerBank) -> None:
    path = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [200.0, 0.0]]))
    states, actions, outs = _drive(bank, 0, lambda x: Scene(x, path, np.zeros((0, 6))), np.array([0, 0, 9.0, 0]), 8)
    assert all(o.ok for o in outs)
    assert states[-1, 2] < 0.05
    assert np.all(states[:, 2] >= 0)
    vp = bank.vehicle
    assert np.all(actions[:, 0] >= -vp.brake_max) and np.all(actions[:, 0] <= vp.accel_max)
    assert np.all(np.abs(actions[:, 1]) <= vp.steer_max)
    assert np.all(np.abs([o.plan[:, 2].min() for o in outs]) >= 0)


@pytest.mark.parametrize("index", [1, 4, 8])
def test_free_road_settles_on_v_ref_and_the_centreline(bank: ControllerBank, index: int) -> None:
    path = _arc_path(40.0, 220.0)
    states, _, outs = _drive(bank, index, lambda x: Scene(x, path, np.zeros((0, 6))),
                             np.array([0.0, -0.5, 4.0, 0.05]), 15)
    assert all(o.ok for o in outs)
    v_ref = bank[index].v_ref
    last = states[-20:]
    assert np.all(np.abs(last[:, 2] - v_ref) <= 0.3)
    assert max(abs(path.project(s[:2])[1]) for s in last) <= 0.2


def test_no_controller_hits_a_stopped_car_ahead(bank: ControllerBank) -> None:
    path = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [300.0, 0.0]]))
    car = np.array([[35.0, 0.0, 0.0, 0.0, 4.5, 1.8]])
    vp = bank.vehicle
    for index in range(len(bank)):
        states, _, outs = _drive(bank, index, lambda x: Scene(x, path, car), np.array([0.0, 0.0, 8.0, 0.0]), 20)
        assert all(o.ok for o in outs), bank[index].name
        for s in states:
            assert not _boxes_overlap(np.array([s[0], s[1], s[3], vp.length, vp.width]), car[0, [0, 1, 3, 4, 5]])
        assert states[-1, 2] < 0.2, f"{bank[index].name} does not wait behind the stopped car"
        assert states[:, 0].max() + vp.length / 2 < car[0, 0] - car[0, 4] / 2


def test_switching_controllers_warm_starts_from_the_last_plan(bank: ControllerBank) -> None:
    path = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [300.0, 0.0]]))
    bank.reset()
    x = np.array([0.0, 0.0, 6.0, 0.0])
    for _ in range(10):
        out = bank.act(7, Scene(x, path, np.zeros((0, 6))))
        x = step(x, out.action, bank.vehicle)
    switched = bank.act(6, Scene(x, path, np.zeros((0, 6))))
    assert bank.last_index == 6 and switched.ok
    # a cold controller that does not know the last action jumps further (rate cost, warm start)
    cold = make_controller(bank.spec, bank[6].v_ref).act(Scene(x, path, np.zeros((0, 6))))
    assert abs(switched.action[0] - out.action[0]) < abs(cold.action[0] - out.action[0])


def test_default_predictor_never_reads_future_poses(bank: ControllerBank) -> None:
    path = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [300.0, 0.0]]))
    car = np.array([[30.0, 0.0, 2.0, 0.0, 4.5, 1.8]])
    ego = np.array([0.0, 0.0, 6.0, 0.0])
    bogus = np.zeros((1, 60, 3))  # "the car will be at the origin": must be ignored
    bank.reset()
    plain = bank.act(5, Scene(ego, path, car))
    bank.reset()
    with_future = bank.act(5, Scene(ego, path, car, predicted=bogus))
    np.testing.assert_array_equal(plain.plan, with_future.plan)


def test_nan_in_the_observation_is_a_clear_error(bank: ControllerBank) -> None:
    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [50.0, 0.0]]))
    with pytest.raises(ValueError, match="ego"):
        Scene(np.array([0.0, np.nan, 5.0, 0.0]), path, np.zeros((0, 6)))
    with pytest.raises(ValueError, match="obstacles"):
        Scene(np.zeros(4), path, np.array([[1.0, 2.0, np.inf, 0.0, 4.5, 1.8]]))
    with pytest.raises(ValueError, match="path.xy"):
        ReferencePath.from_polyline(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="left_bound"):
        Scene(np.zeros(4), path, np.zeros((0, 6)), left_bound=np.array([[0.0, 1.0], [np.nan, 1.0]]))


def _write_spec(tmp_path: Path, old: str, new: str) -> Path:
    text = BANK_FILE.read_text()
    assert old in text
    out = tmp_path / "bank.toml"
    out.write_text(text.replace(old, new, 1))
    return out


@pytest.mark.parametrize("old,new,key", [
    ("wheelbase = 2.7", "", "bank.vehicle.wheelbase: missing required key"),
    ("horizon = 40", "horizon = 0", "bank.horizon: expected a positive value"),
    ("obstacle_q2 = 20.0", "obstacle_q2 = -1.0", "bank.barrier.obstacle_q2: expected a positive value"),
    ("lateral = 10.0", "lateral = 0.0", "bank.weights.lateral: expected a positive value"),
    ("margin = 0.3", "", "bank.safety.margin: missing required key"),
])
def test_bad_spec_names_the_file_and_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = _write_spec(tmp_path, old, new)
    with pytest.raises(SpecError) as info:
        load_bank(path)
    assert str(path) in str(info.value) and key in str(info.value)
    assert "\n" not in str(info.value)


def test_ipopt_planner_is_a_bank_member(tmp_path: Path) -> None:
    bank = load_bank(_write_spec(tmp_path, 'planner = "cilqr"', 'planner = "ipopt"'))
    assert bank.names[0] == "ipopt:0"
    path = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [300.0, 0.0]]))
    out = bank.act(4, Scene(np.array([0.0, 0.3, 3.0, 0.0]), path, np.zeros((0, 6))))
    assert out.ok and out.action[0] > 0  # below v_ref = 5 m/s: it accelerates
    assert np.all(np.isfinite(out.plan))


def test_kernels_compiled_without_reference_counts_neither_allocate_nor_return_an_array() -> None:
    """A function compiled with ``_nrt=False`` that returned an array would have it freed twice by its caller
    (a corrupted heap, seen as a crash far from the cause); one that allocated would not compile."""
    import ast
    import inspect

    from hctrl_sumo.planning import ilqr_kernels
    from hctrl_sumo.vehicle import bicycle

    checked = []
    for module in (ilqr_kernels, bicycle):
        tree = ast.parse(inspect.getsource(module))
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef):
                continue
            flags = [kw for d in node.decorator_list if isinstance(d, ast.Call) for kw in d.keywords]
            if not any(kw.arg == "_nrt" and isinstance(kw.value, ast.Constant) and kw.value.value is False
                       for kw in flags):
                continue
            checked.append(node.name)
            returns = ast.unparse(node.returns) if node.returns is not None else "None"
            assert "ndarray" not in returns, f"{module.__name__}.{node.name} returns {returns}"
            for sub in ast.walk(node):
                if isinstance(sub, ast.Return) and isinstance(sub.value, ast.Name):
                    assert sub.value.id not in {a.arg for a in node.args.args}, \
                        f"{module.__name__}.{node.name} returns its argument {sub.value.id}"
                if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Attribute):
                    assert sub.func.attr not in {"zeros", "empty", "full", "copy", "ones", "empty_like"}, \
                        f"{module.__name__}.{node.name} allocates ({sub.func.attr})"
    assert {"trial", "_cost_pass", "_derivatives", "_backward", "advance_jac"} <= set(checked)
