"""Bad TOML specs, generated: every malformed controller bank, run or scenario spec gives one line naming the file
and the key, and never another exception or a hang; every well-formed variation still loads."""

from __future__ import annotations

import copy
import dataclasses
import math
import tempfile
import tomllib
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hctrl_sumo.agents.runspec import DEFAULT_RUN_SPEC, RunSpec, load_run_spec
from hctrl_sumo.dataset.scenario import DatasetScenarioSpec, ScenarioSpec, read_spec_file
from hctrl_sumo.dataset.scenario import load_spec_file as load_scenario_spec
from hctrl_sumo.errors import HctrlError, ScenarioError, SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR, SCENARIOS_DIR
from hctrl_sumo.planning.bank import BankSpec, load_spec_file
from hctrl_sumo.spec import read_toml
from strategies import Hang, assert_one_line, deadline, tally, toml_dumps  # noqa: F401

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@dataclass(frozen=True)
class Leaf:
    """One key of a spec: its path from the top of the file, type, checks and whether it must be given."""

    path: tuple[str, ...]
    tp: Any
    meta: typing.Mapping[str, Any]
    required: bool

    @property
    def dotted(self) -> str:
        return ".".join(self.path)


def _leaves(cls: type, prefix: tuple[str, ...]) -> list[Leaf]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        out.append(Leaf((*prefix, f.name), tp, f.metadata, required))
        if dataclasses.is_dataclass(tp):
            out += _leaves(tp, (*prefix, f.name))
    return out


@dataclass(frozen=True)
class SpecCase:
    """A spec class, the bundled file it is checked against, its table and loader."""

    name: str
    cls: type
    base: Path
    table: str
    load: Callable[[Path], Any]
    error: type[HctrlError]
    cross_field: tuple[str, ...]  # keys checked against another key in __post_init__

    @property
    def data(self) -> dict[str, Any]:
        return tomllib.loads(self.base.read_text(encoding="utf-8"))

    @property
    def leaves(self) -> list[Leaf]:
        return _leaves(self.cls, (self.table,))


CASES = [
    SpecCase("bank", BankSpec, CONTROLLERS_DIR / "cilqr9.toml", "bank", load_spec_file, SpecError, ("lr", "wheelbase")),
    SpecCase("run", RunSpec, DEFAULT_RUN_SPEC, "run", load_run_spec, SpecError,
             ("exploration_initial_eps", "exploration_final_eps")),
    SpecCase("scenario", ScenarioSpec, SCENARIOS_DIR / "intersection.toml", "scenario", load_scenario_spec,
             ScenarioError, ("start_frames", "name")),
    SpecCase("dataset scenario", DatasetScenarioSpec, SCENARIOS_DIR / "sr_paper.toml", "scenario", read_spec_file,
             ScenarioError, ("start_frames", "name")),
]
IDS = [c.name for c in CASES]


def _get(data: dict[str, Any], path: tuple[str, ...]) -> Any:
    for key in path:
        data = data[key]
    return data


def _set(data: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    for key in path[:-1]:
        data = data.setdefault(key, {})
    data[path[-1]] = value


def _delete(data: dict[str, Any], path: tuple[str, ...]) -> None:
    for key in path[:-1]:
        data = data[key]
    data.pop(path[-1], None)


def _expect_error(case: SpecCase, test: str, text: str | bytes, *names: str) -> None:
    """Loading ``text`` as ``case``'s spec raises one line naming the file and ``names``, within 2 s."""
    with tempfile.TemporaryDirectory() as d, tally(case.name, test):
        path = Path(d) / case.base.name
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        with deadline(2.0), pytest.raises(HctrlError) as info:
            case.load(path)
        assert_one_line(info.value, path, *names, kind=case.error)


def _loads(case: SpecCase, test: str, data: dict[str, Any]) -> Any:
    with tempfile.TemporaryDirectory() as d, tally(case.name, test):
        path = Path(d) / case.base.name
        path.write_text(toml_dumps(data), encoding="utf-8")
        with deadline(2.0):
            return case.load(path)


# --- values that can never be right for a key --------------------------------------------------------------------

_scalars = st.one_of(st.text(max_size=12), st.booleans(), st.integers(), st.floats())
_junk = st.one_of(_scalars, st.lists(_scalars, max_size=3),
                  st.dictionaries(st.text(min_size=1, max_size=6), _scalars, max_size=2))
_not_number = st.one_of(st.text(max_size=12), st.booleans(), st.lists(_scalars, max_size=3),
                        st.dictionaries(st.text(min_size=1, max_size=6), _scalars, max_size=2))


def _scalar_type(tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _scalar_type(next(a for a in typing.get_args(tp) if a is not type(None)))
    return tp


def _wrong_type(tp: Any) -> st.SearchStrategy[Any]:
    tp = _scalar_type(tp)
    if tp is float:
        return _not_number
    if tp is int:
        return st.one_of(_not_number, st.floats())
    if tp is bool:  # TOML's true/false only: 0, 1, "yes" are refused, not read as truth values
        return st.one_of(st.integers(), st.floats(), st.text(max_size=6), st.lists(_scalars, max_size=2))
    if tp is str:
        return st.one_of(st.integers(), st.floats(), st.booleans(), st.lists(_scalars, max_size=2),
                         st.dictionaries(st.text(min_size=1, max_size=6), _scalars, max_size=2))
    if typing.get_origin(tp) is tuple:
        elem = typing.get_args(tp)[0]
        return st.one_of(
            st.one_of(st.text(max_size=8), st.integers(), st.floats(), st.booleans(),
                      st.dictionaries(st.text(min_size=1, max_size=6), _scalars, max_size=2)),
            st.tuples(st.lists(st.just(1), max_size=3), _wrong_type(elem)).map(lambda t: [*t[0], t[1]]),
        )
    if dataclasses.is_dataclass(tp):
        return st.one_of(_scalars, st.lists(_scalars, max_size=2))
    raise AssertionError(f"no strategy for {tp!r}")


def _out_of_range(leaf: Leaf) -> st.SearchStrategy[Any] | None:
    """Numbers that break one of the key's declared checks (None when it declares none)."""
    tp = _scalar_type(leaf.tp)
    elem = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else tp
    if elem not in (int, float):
        return None
    m = leaf.meta
    options: list[st.SearchStrategy[Any]] = []
    if elem is float:
        options += [st.sampled_from([math.nan, math.inf, -math.inf, 10**400, -(10**400)])]
    ints = elem is int
    if m.get("positive"):
        options.append(st.integers(max_value=0) if ints else st.floats(max_value=0.0, allow_nan=False))
    if m.get("non_negative"):
        options.append(st.integers(max_value=-1) if ints
                       else st.floats(max_value=0.0, exclude_max=True, allow_nan=False))
    if "min" in m:
        options.append(st.integers(max_value=math.ceil(m["min"]) - 1) if ints
                       else st.floats(max_value=m["min"], exclude_max=True, allow_nan=False))
    if "max" in m:
        options.append(st.integers(min_value=math.floor(m["max"]) + 1) if ints
                       else st.floats(min_value=m["max"], exclude_min=True, allow_nan=False))
    if not options:
        return None
    bad = st.one_of(options)
    if elem is not tp:  # an array: one bad element among good ones (the declared checks apply to each)
        return st.tuples(st.integers(0, 2), bad).map(lambda t: _BadElement(*t))
    return bad


@dataclass(frozen=True)
class _BadElement:
    index: int
    value: Any

    def array(self, tp: Any, current: list[Any]) -> list[Any]:
        """``current`` (or [1]) resized to fit ``tp``, with this element put in."""
        args = typing.get_args(tp)
        n = max(len(current), self.index + 1) if args[-1] is Ellipsis else len(args)
        arr = ((list(current) or [1]) * n)[:n]
        arr[self.index % n] = self.value
        return arr


def _keys_of(case: SpecCase, table: tuple[str, ...]) -> set[str]:
    if len(table) == 0:
        return {case.table}
    return {leaf.path[-1] for leaf in case.leaves if leaf.path[:-1] == table}


def _tables(case: SpecCase) -> list[tuple[str, ...]]:
    return [(), (case.table,), *[leaf.path for leaf in case.leaves if dataclasses.is_dataclass(leaf.tp)]]


# --- generated bad specs ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES, ids=IDS)
@SETTINGS
@given(data=st.data())
def test_wrong_type_names_the_key(case: SpecCase, data: st.DataObject) -> None:
    leaf = data.draw(st.sampled_from(case.leaves))
    value = data.draw(_wrong_type(leaf.tp))
    spec = case.data
    _set(spec, leaf.path, value)
    _expect_error(case, "wrong type", toml_dumps(spec), leaf.dotted)


@pytest.mark.parametrize("case", CASES, ids=IDS)
@SETTINGS
@given(data=st.data())
def test_out_of_range_value_names_the_key(case: SpecCase, data: st.DataObject) -> None:
    choices = [x for x in case.leaves if _out_of_range(x) is not None]
    leaf = data.draw(st.sampled_from(choices))
    bad = data.draw(_out_of_range(leaf))
    spec = case.data
    if isinstance(bad, _BadElement):
        bad = bad.array(_scalar_type(leaf.tp), _get(spec, leaf.path[:-1]).get(leaf.path[-1], []))
    _set(spec, leaf.path, bad)
    _expect_error(case, "out of range", toml_dumps(spec), leaf.dotted)


@pytest.mark.parametrize("case", CASES, ids=IDS)
@SETTINGS
@given(data=st.data())
def test_unknown_key_names_the_table_and_key(case: SpecCase, data: st.DataObject) -> None:
    table = data.draw(st.sampled_from(_tables(case)))
    known = _keys_of(case, table)
    key = data.draw(st.text(min_size=1, max_size=12).filter(lambda k: k not in known))
    spec = case.data
    _set(spec, (*table, key), data.draw(_junk))
    where = f"{'.'.join(table)}: " if table else ""
    _expect_error(case, "unknown key", toml_dumps(spec), f"{where}unknown key {key!r}")


@pytest.mark.parametrize("case", [c for c in CASES if any(x.required for x in c.leaves)],
                         ids=[c.name for c in CASES if any(x.required for x in c.leaves)])
@SETTINGS
@given(data=st.data())
def test_missing_required_key_names_it(case: SpecCase, data: st.DataObject) -> None:
    required = [x for x in case.leaves if x.required]
    leaf = data.draw(st.sampled_from(required))
    spec = case.data
    _delete(spec, leaf.path)
    _expect_error(case, "missing key", toml_dumps(spec), leaf.dotted, "missing")


def test_every_bundled_spec_has_required_keys() -> None:
    """The generated-missing-key test above has something to remove for the bank and scenario specs."""
    assert [x.dotted for x in CASES[0].leaves if x.required][:2] == ["bank.dt", "bank.horizon"]
    assert "scenario.map" in [x.dotted for x in CASES[2].leaves if x.required]


@pytest.mark.parametrize("case", CASES, ids=IDS)
@SETTINGS
@given(data=st.data())
def test_raw_text_damage(case: SpecCase, data: st.DataObject) -> None:
    """Truncated text loads or fails with one line; random bytes, stray non-UTF-8 bytes, deep nesting and
    integers of thousands of digits always fail with one line naming the file."""
    text = case.base.read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "bytes", "non-utf8", "nesting", "digits", "empty"]))
    if kind == "truncate":
        cut = data.draw(st.integers(0, len(text) - 1))
        with tempfile.TemporaryDirectory() as d, tally(case.name, "truncated"):
            path = Path(d) / case.base.name
            path.write_bytes(text[:cut])
            try:
                with deadline(2.0):
                    case.load(path)
            except HctrlError as exc:
                assert_one_line(exc, path, kind=case.error)
        return
    if kind == "bytes":
        bad = data.draw(st.binary(max_size=400))
    elif kind == "non-utf8":
        at = data.draw(st.integers(0, len(text)))
        junk = data.draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xe2\x82", b"\xf0\x9f\x98", b"\x80"]))
        bad = text[:at] + junk + text[at:]
    elif kind == "nesting":
        depth = data.draw(st.integers(2_000, 50_000))
        opener = data.draw(st.sampled_from(["[", "{a = "]))
        closer = "]" if opener == "[" else "}"
        bad = (f"[{case.table}]\nx = " + opener * depth + "1" + closer * depth + "\n").encode()
    elif kind == "digits":
        n = data.draw(st.integers(400, 20_000))
        bad = (f"[{case.table}]\nx = 1" + "0" * n + "\n").encode()
    else:
        bad = data.draw(st.sampled_from([b"", b"\n", b"   \n\t\n", b"# only a comment\n"]))
    if kind == "bytes" and _is_valid_toml_with_table(bad, case.table):
        return
    _expect_error(case, f"raw {kind}", bad)


def _is_valid_toml_with_table(raw: bytes, table: str) -> bool:
    try:
        return table in tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError, RecursionError):
        return False


# --- well-formed variations still load ------------------------------------------------------------------------


def _valid_number(leaf: Leaf) -> st.SearchStrategy[Any] | None:
    tp = _scalar_type(leaf.tp)
    if tp not in (int, float):
        return None
    m = leaf.meta
    lo = m.get("min", 0 if (m.get("positive") or m.get("non_negative")) else None)
    hi = m.get("max")
    if tp is int:
        lo_i = (lo + 1 if m.get("positive") and lo == 0 else math.ceil(lo)) if lo is not None else -(10**6)
        return st.integers(lo_i, math.floor(hi) if hi is not None else lo_i + 10**6)
    floats = st.floats(min_value=lo, max_value=hi if hi is not None else 1e6, allow_nan=False,
                       exclude_min=bool(m.get("positive") and lo == 0))
    # An integer is a fine value for a float key.
    ints = st.integers(math.ceil(lo) + (1 if m.get("positive") and lo == 0 else 0) if lo is not None else -(10**6),
                       math.floor(hi) if hi is not None else 10**6)
    return st.one_of(floats, ints)


@pytest.mark.parametrize("case", CASES, ids=IDS)
@SETTINGS
@given(data=st.data())
def test_in_range_values_load_exactly(case: SpecCase, data: st.DataObject) -> None:
    choices = [x for x in case.leaves if x.path[-1] not in case.cross_field and _valid_number(x) is not None]
    leaf = data.draw(st.sampled_from(choices))
    value = data.draw(_valid_number(leaf))
    spec = case.data
    _set(spec, leaf.path, value)
    loaded = _loads(case, "in range", spec)
    assert loaded is not None
    if isinstance(loaded, case.cls):
        obj: Any = loaded
        for key in leaf.path[1:]:
            obj = getattr(obj, key)
        assert obj == value and type(obj) is _scalar_type(leaf.tp)


# --- regressions -----------------------------------------------------------------------------------------------


def test_integer_beyond_float_range_is_a_spec_error(tmp_path: Path) -> None:
    spec = CASES[0].data
    spec["bank"]["vehicle"]["length"] = 10**400
    path = tmp_path / "bank.toml"
    path.write_text(toml_dumps(spec))
    with pytest.raises(SpecError) as info:
        load_spec_file(path)
    assert_one_line(info.value, path, "bank.vehicle.length", "too large")


@pytest.mark.parametrize("body", ["x = " + "[" * 100_000 + "]" * 100_000, "x = " + "{a = " * 3_000 + "1" + "}" * 3_000,
                                  "x = 1" + "0" * 5_000])
def test_deep_nesting_and_huge_integers_are_not_valid_toml(tmp_path: Path, body: str) -> None:
    path = tmp_path / "deep.toml"
    path.write_text(f"[bank]\n{body}\n")
    with pytest.raises(SpecError) as info:
        read_toml(path)
    assert_one_line(info.value, path, "not valid TOML")


def test_unknown_key_with_a_line_break_stays_one_line(tmp_path: Path) -> None:
    path = tmp_path / "bank.toml"
    path.write_text(CASES[0].base.read_text() + '\n"x\\ny" = 1\n')
    with pytest.raises(SpecError) as info:
        load_spec_file(path)
    assert_one_line(info.value, path, "unknown key 'x\\ny'")
