"""Shared fixtures: the real INTERACTION folders (skip without HCTRL_INTERACTION_DIR, HCTRL_INTERACTION_SR_DIR)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def _folder_of(variable: str, what: str) -> Path:
    value = os.environ.get(variable)
    if not value:
        pytest.skip(f"{variable} is not set ({what} not available)")
    path = Path(value)
    if not path.is_dir():
        pytest.skip(f"{variable}={value} is not a folder")
    return path


@pytest.fixture(scope="session")
def interaction_dir() -> Path:
    return _folder_of("HCTRL_INTERACTION_DIR", "real INTERACTION files")


@pytest.fixture(scope="session")
def interaction_sr_dir() -> Path:
    """A dataset folder with two or more SR recordings (000 and 002), for train on one, test on the other."""
    return _folder_of("HCTRL_INTERACTION_SR_DIR", "real SR recordings 000 and 002")


# CI runs the generated-input tests on the same examples every time (a failure there is reproducible);
# elsewhere hypothesis draws new examples on every run.
if os.environ.get("CI"):
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, print_blob=True)
    settings.load_profile("ci")
