"""Strict JSON: the one writer turns undefined numbers into null; the suite's own check finds NaN and Infinity in
files and printed output (it runs on every test, tests/conftest.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from conftest import _written_problems, strict_json_problem
from hctrl_sumo.fileio import atomic_write_json, json_text


def test_undefined_numbers_become_null_at_any_depth() -> None:
    obj = {"median": math.nan, "max": np.float64("inf"), "rows": [(1.5, -math.inf), {"k": [np.float64(2.0)]}],
           "n": 3, "ok": True, "none": None}
    text = json_text(obj)
    assert text == ('{"median": null, "max": null, "rows": [[1.5, null], {"k": [2.0]}], "n": 3, "ok": true, '
                    '"none": null}')
    assert strict_json_problem(text, lines=False) is None


def test_written_json_files_are_strict(tmp_path: Path) -> None:
    atomic_write_json(tmp_path / "r.json", {"position_error_m": {"median": math.nan, "max": 0.25}})
    assert json.loads((tmp_path / "r.json").read_text()) == {"position_error_m": {"median": None, "max": 0.25}}
    assert _written_problems() == []


def test_the_suite_check_finds_nan_and_infinity(tmp_path: Path) -> None:
    """What json.dumps writes by default (NaN, Infinity) is found in files and in printed lines; text that is no
    JSON at all (a table, a deliberately broken journal) is left alone."""
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"median": math.nan}))
    journal = tmp_path / "episodes.jsonl"
    journal.write_text('{"episode": 0}\n{"episode": 1, "ttc": Infinity}\n')
    (tmp_path / "fine.json").write_text('{"a": null}')
    problems = _written_problems()
    assert len(problems) == 2 and str(bad) in problems[0] and "NaN" in problems[0], problems
    assert str(journal) in problems[1] and "Infinity" in problems[1], problems
    assert "-Infinity" in strict_json_problem('progress\n{"x": -Infinity}\n', lines=True)
    assert strict_json_problem('name: value\n{"x": 1}\n{"cut": ', lines=True) is None
    assert _written_problems() == []
