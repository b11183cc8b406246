"""The benchmarks in bench/ still fit the package they measure: each imports, and bench/env.py's per-part timing
wraps methods that exist (a rename in the package would otherwise break the benchmark, not a test)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"


def _load(name: str):
    sys.path.insert(0, str(BENCH))  # the benchmarks import each other by file name
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCH.glob("*.py")))
def test_every_benchmark_imports_and_has_a_main(name: str) -> None:
    module = _load(name)
    assert callable(getattr(module, "main", None)), f"bench/{name}.py has no main()"


def test_the_env_benchmarks_parts_wrap_methods_of_the_package() -> None:
    parts = _load("env").PARTS
    assert set(parts) == {"planning", "sumo", "replay", "observation", "checks"}
    for part, targets in parts.items():
        for owner, method in targets:
            assert callable(owner.__dict__.get(method)), f"{part}: {owner.__name__}.{method} is not defined there"
