"""Bad TOML specs: every malformed spec gives one line naming the file and the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from hctrl_sumo.errors import SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning.bank import load_spec_file
from hctrl_sumo.spec import read_toml
from strategies import assert_one_line, toml_dumps


# --- regressions -----------------------------------------------------------------------------------------------


def test_integer_beyond_float_range_is_a_spec_error(tmp_path: Path) -> None:
    spec = tomllib.loads((CONTROLLERS_DIR / "cilqr9.toml").read_text())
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
    path.write_text((CONTROLLERS_DIR / "cilqr9.toml").read_text() + '\n"x\\ny" = 1\n')
    with pytest.raises(SpecError) as info:
        load_spec_file(path)
    assert_one_line(info.value, path, "unknown key 'x\\ny'")
