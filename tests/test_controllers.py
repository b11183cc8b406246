"""A bank of members of different kinds: specs with [[bank.member]] tables, per-member values, the IDM planner,
a user's class by path, and malformed banks answered in one line."""

from __future__ import annotations

import re
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.errors import SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning.bank import ControllerBank, load_bank, load_members
from hctrl_sumo.planning.scene import ReferencePath, Scene
from tests.strategies import assert_one_line

SHARED = re.sub(r"(?m)^(planner|v_refs) = .*\n", "", (CONTROLLERS_DIR / "cilqr9.toml").read_text(encoding="utf-8"))
PATH = ReferencePath.from_polyline(np.array([[-10.0, 0.0], [400.0, 0.0]]))
LEFT, RIGHT = np.array([[-10.0, 3.5], [400.0, 3.5]]), np.array([[-10.0, -3.5], [400.0, -3.5]])
CAR = (4.5, 1.8)


def write_bank(tmp_path: Path, members: str, name: str = "bank.toml") -> Path:
    path = tmp_path / name
    path.write_text(SHARED + textwrap.dedent(members), encoding="utf-8")
    return path


def drive(bank: ControllerBank, index: int, obstacles, seconds: float, ego=(0.0, 0.0, 5.0, 0.0)) -> np.ndarray:
    """The ego's states (one per 0.1 s) driven by member ``index`` in closed loop; ``obstacles(t)`` (M, 6)."""
    bank.reset()
    state, states = np.array(ego, dtype=float), []
    for k in range(int(round(seconds / bank.dt))):
        out = bank.act(index, Scene(state, PATH, np.asarray(obstacles(k * bank.dt), dtype=float).reshape(-1, 6),
                                    LEFT, RIGHT))
        assert out.ok, out.failure
        state = out.plan[1].copy()
        states.append(state)
    return np.array(states)


def idm_bank(tmp_path: Path, v_ref: float = 8.0, **params: float) -> ControllerBank:
    table = "".join(f"{k} = {v}\n" for k, v in params.items())
    return load_bank(write_bank(tmp_path, f"""
        [[bank.member]]
        name = "idm"
        kind = "idm"
        v_ref = {v_ref}
        [bank.member.params]
        {table}"""))


# -- the paper's nine as before ------------------------------------------------------------------------------

def test_cilqr9_written_as_member_tables_is_the_same_bank(tmp_path: Path) -> None:
    members = "".join(f"""
        [[bank.member]]
        name = "cilqr:{v:g}"
        kind = "cilqr"
        v_ref = {v}
        """ for v in (0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0))
    nine, tables = load_bank("cilqr9"), load_bank(write_bank(tmp_path, members))
    assert nine.names == tables.names == [f"cilqr:{v}" for v in (0, 2, 3, 4, 5, 6, 7, 8, 9)]
    assert nine.digest == tables.digest
    obstacle = lambda t: [[25.0 + 3.0 * t, 0.0, 3.0, 0.0, *CAR]]  # noqa: E731
    assert np.array_equal(drive(nine, 6, obstacle, 3.0), drive(tables, 6, obstacle, 3.0))


# -- per-member values -----------------------------------------------------------------------------------------

def test_a_defensive_member_keeps_a_longer_gap_than_an_aggressive_one(tmp_path: Path) -> None:
    bank = load_bank(write_bank(tmp_path, """
        [[bank.member]]
        name = "defensive"
        kind = "cilqr"
        v_ref = 9.0
        [bank.member.safety]
        time_gap = 1.5

        [[bank.member]]
        name = "aggressive"
        kind = "cilqr"
        v_ref = 9.0
        horizon = 30
        [bank.member.safety]
        time_gap = 0.3
        margin = 0.2
        """))
    assert [m.safety.time_gap for m in bank.members] == [1.5, 0.3]
    assert [m.safety.margin for m in bank.members] == [0.3, 0.2]  # the shared value where not overridden
    assert [m.horizon for m in bank.members] == [40, 30]
    assert bank.digest != load_bank("cilqr9").digest
    leader = lambda t: [[20.0 + 4.0 * t, 0.0, 4.0, 0.0, *CAR]]  # noqa: E731
    gaps = [20.0 + 4.0 * 8.0 - drive(bank, k, leader, 8.0)[-1, 0] for k in range(2)]
    assert gaps[0] > gaps[1] + 1.0, gaps
    # a member's shorter plan is brought to the bank's horizon for the plan features
    assert bank.plan(1, Scene(np.array([0.0, 0.0, 5.0, 0.0]), PATH, np.zeros((0, 6)))).plan.shape == (41, 4)


# -- the IDM -------------------------------------------------------------------------------------------------

def test_idm_reaches_its_desired_speed_on_a_free_road_and_tracks_the_centreline(tmp_path: Path) -> None:
    states = drive(idm_bank(tmp_path, 8.0), 0, lambda t: [], 20.0, ego=(0.0, 1.0, 3.0, 0.1))
    assert abs(states[-1, 2] - 8.0) < 0.05
    assert abs(states[50:, 1]).max() < 0.1  # a metre off the centreline at the start, within 0.1 m after 5 s
    assert abs(states[:, 1]).max() <= 1.0 + 1e-6


def test_idm_stops_behind_a_standing_car_at_its_minimum_gap(tmp_path: Path) -> None:
    states = drive(idm_bank(tmp_path, 8.0, min_gap=2.5), 0, lambda t: [[60.0, 0.0, 0.0, 0.0, *CAR]], 30.0)
    gap = 60.0 - states[-1, 0] - CAR[0]
    assert states[-1, 2] < 0.05 and 2.0 < gap < 3.0, (gap, states[-1])


@pytest.mark.parametrize("headway", [1.0, 2.0])
def test_idm_follows_a_leader_at_its_time_headway(tmp_path: Path, headway: float) -> None:
    leader = lambda t: [[30.0 + 5.0 * t, 0.0, 5.0, 0.0, *CAR]]  # noqa: E731
    states = drive(idm_bank(tmp_path, 10.0, time_headway=headway, min_gap=2.0), 0, leader, 40.0)
    gap = 30.0 + 5.0 * 40.0 - states[-1, 0] - CAR[0]
    # the IDM's steady gap behind a leader at 5 m/s, with v_ref 10: s* / sqrt(1 - (v / v_ref)^4)
    expected = (2.0 + 5.0 * headway) / np.sqrt(1.0 - 0.5 ** 4)
    assert abs(states[-1, 2] - 5.0) < 0.05 and abs(gap - expected) < 0.5, (gap, expected)


def test_idm_yields_to_a_crossing_car_that_arrives_first_and_goes_when_it_is_first(tmp_path: Path) -> None:
    bank = idm_bank(tmp_path, 8.0)

    def crossing(start_y: float):  # a car crossing the route at x = 40 at 10 m/s, from the right
        return lambda t: [[40.0, start_y + 10.0 * t, 10.0, np.pi / 2, *CAR]]

    # it reaches the crossing after 2 s; the ego, at 8 m/s from 20 m before, would be there at the same time
    states = drive(bank, 0, crossing(-20.0), 8.0, ego=(20.0, 0.0, 8.0, 0.0))
    car_y = -20.0 + 10.0 * 0.1 * np.arange(1, len(states) + 1)
    near = np.abs(car_y) < 0.5 * (CAR[0] + CAR[1]) + 1.0
    assert (states[near, 0] < 40.0 - 0.5 * (CAR[0] + CAR[1])).all()  # kept out while the car crosses
    assert states[-1, 0] > 50.0  # and went on after it
    # the same car 8 s away: the ego clears the crossing first and does not slow down for it
    states = drive(bank, 0, crossing(-80.0), 3.0, ego=(20.0, 0.0, 8.0, 0.0))
    assert states[:, 2].min() > 7.9


# -- a user's class --------------------------------------------------------------------------------------------

USER_MODULE = '''
import numpy as np
from hctrl_sumo.planning.controller import BaseController
from hctrl_sumo.planning.scene import ControlOutput


class Creep(BaseController):
    """Brakes or accelerates towards a fixed speed, straight ahead."""

    def __init__(self, speed=1.0, gain=1.0):
        self.speed, self.gain = float(speed), float(gain)

    def act(self, scene, warm_start=None, u_prev=None):
        h, dt = self.setup.horizon, self.setup.dt
        a = self.gain * (self.speed - scene.ego[2])
        plan = np.repeat(scene.ego[None], h + 1, axis=0)
        plan[:, 0] += np.arange(h + 1) * dt * scene.ego[2]
        return ControlOutput(np.array([a, 0.0]), True, None, plan, 0.0, np.tile([a, 0.0], (h, 1)))


class NoAct:
    def reset(self):
        pass


class BadPlan(Creep):
    def act(self, scene, warm_start=None, u_prev=None):
        out = super().act(scene)
        return ControlOutput(out.action, True, None, out.plan[:3], 0.0)
'''


@pytest.fixture
def user_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    (tmp_path / "user_controllers.py").write_text(USER_MODULE, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "user_controllers"
    sys.modules.pop("user_controllers", None)


def test_a_class_by_path_plans_in_the_bank_with_its_parameters(tmp_path: Path, user_module: str) -> None:
    bank = load_bank(write_bank(tmp_path, f"""
        [[bank.member]]
        name = "creep"
        class = "{user_module}:Creep"
        v_ref = 1.0
        [bank.member.params]
        speed = 2.0
        gain = 0.5
        """))
    creep = bank[0]
    assert (bank.names, creep.speed, creep.gain, creep.setup.v_ref, creep.setup.horizon) == (["creep"], 2.0, 0.5,
                                                                                             1.0, 40)
    out = bank.act(0, Scene(np.array([0.0, 0.0, 4.0, 0.0]), PATH, np.zeros((0, 6))))
    assert out.action[0] == pytest.approx(-1.0)


def test_a_class_that_breaks_its_contract_while_planning_is_named(tmp_path: Path, user_module: str) -> None:
    from hctrl_sumo.errors import ControllerError

    bank = load_bank(write_bank(tmp_path, f"""
        [[bank.member]]
        name = "bad"
        class = "{user_module}:BadPlan"
        """))
    with pytest.raises(ControllerError) as info:
        bank.act(0, Scene(np.array([0.0, 0.0, 4.0, 0.0]), PATH, np.zeros((0, 6))))
    assert_one_line(info.value, "'bad'", "plan must be 41 finite states")


MALFORMED = {
    "unknown kind": ('name = "x"\nkind = "mpcc"', ["bank.member[0]", "'x'", "unknown kind 'mpcc'", "cilqr, ipopt"]),
    "kind and class": ('name = "x"\nkind = "idm"\nv_ref = 3.0\nclass = "a.b:C"', ["'x'", "not both"]),
    "neither": ('name = "x"\nv_ref = 3.0', ["'x'", "either kind or class"]),
    "no v_ref": ('name = "x"\nkind = "cilqr"', ["'x'", "v_ref", "missing"]),
    "no name": ('kind = "cilqr"\nv_ref = 3.0', ["bank.member[0].name", "missing"]),
    "bad name": ('name = "a b"\nkind = "sumo"', ["'a b'", "name"]),
    "override key": ('name = "x"\nkind = "cilqr"\nv_ref = 3.0\n[bank.member.safety]\ntime_gaps = 1.0',
                     ["'x'", "safety", "unknown key 'time_gaps'"]),
    "override value": ('name = "x"\nkind = "cilqr"\nv_ref = 3.0\n[bank.member.safety]\ntime_gap = -1.0',
                       ["'x'", "safety.time_gap", ">= 0"]),
    "idm params": ('name = "x"\nkind = "idm"\nv_ref = 3.0\n[bank.member.params]\nheadway = 1.0',
                   ["'x'", "params", "unknown key 'headway'"]),
    "cilqr params": ('name = "x"\nkind = "cilqr"\nv_ref = 3.0\n[bank.member.params]\nspeed = 1.0',
                     ["'x'", "params", "takes none"]),
    "not importing": ('name = "x"\nclass = "no_such_package.mod:C"', ["'x'", "no_such_package.mod", "does not import"]),
    "no such class": ('name = "x"\nclass = "{mod}:Missing"', ["'x'", "has no 'Missing'"]),
    "not a controller": ('name = "x"\nclass = "{mod}:NoAct"', ["'x'", "not a Controller", "act"]),
    "bad parameters": ('name = "x"\nclass = "{mod}:Creep"\n[bank.member.params]\nsped = 1.0',
                       ["'x'", "Creep(sped) failed", "sped"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_malformed_member_is_one_line_naming_the_file_and_the_member(tmp_path: Path, user_module: str,
                                                                       case: str) -> None:
    body, names = MALFORMED[case]
    path = write_bank(tmp_path, "[[bank.member]]\n" + body.format(mod=user_module) + "\n")
    with pytest.raises(SpecError) as info:
        load_bank(path)
    assert_one_line(info.value, path, *names)


@pytest.mark.parametrize("tail, names", [
    ('v_refs = [1.0]\n[[bank.member]]\nname = "x"\nkind = "sumo"\n', ["not both"]),
    ('[[bank.member]]\nname = "x"\nkind = "sumo"\n[[bank.member]]\nname = "x"\nkind = "sumo"\n',
     ["two members named 'x'"]),
    ("member = 3\n", ["bank.member", "expected [[bank.member]] tables"]),
    ("", ["no members"]),
])
def test_a_malformed_bank_is_one_line_naming_the_file(tmp_path: Path, tail: str, names: list[str]) -> None:
    text = SHARED.replace("[bank]\n", "[bank]\n" + (tail if tail.startswith(("v_refs", "member =")) else ""), 1)
    if not tail.startswith(("v_refs", "member =")):
        text += tail
    elif tail.startswith("v_refs"):
        head, _, members = tail.partition("\n")
        text = SHARED.replace("[bank]\n", f"[bank]\n{head}\n", 1) + members
    path = tmp_path / "bank.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(SpecError) as info:
        load_members(path)
    assert_one_line(info.value, path, *names)
