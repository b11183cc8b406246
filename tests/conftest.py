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
