"""Shared fixtures: the real INTERACTION folder (skips without HCTRL_INTERACTION_DIR)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def interaction_dir() -> Path:
    value = os.environ.get("HCTRL_INTERACTION_DIR")
    if not value:
        pytest.skip("HCTRL_INTERACTION_DIR is not set (real INTERACTION files not available)")
    path = Path(value)
    if not path.is_dir():
        pytest.skip(f"HCTRL_INTERACTION_DIR={value} is not a folder")
    return path


# CI runs the generated-input tests on the same examples every time (a failure there is reproducible);
# elsewhere hypothesis draws new examples on every run.
if os.environ.get("CI"):
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, print_blob=True)
    settings.load_profile("ci")
