"""The bundled scenarios' episodes are the ones recorded in ``tests/data/reference_episodes.npz``: for the same
seeds and controller choices the ego drives the same path and is shown the same traffic, in replay and reactive
mode (equal within 1e-9), so that a change made for speed changes no episode."""

from __future__ import annotations

import numpy as np
import pytest

from reference_episodes import CASES, DATA, case_key, make, record

_ENVS: dict = {}


@pytest.fixture(scope="module")
def envs():
    yield _ENVS
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


@pytest.mark.slow
@pytest.mark.parametrize("scenario, agents, seed", CASES)
def test_episode_is_the_recorded_one(envs, scenario, agents, seed):
    key = (scenario, agents)
    if key not in envs:
        envs[key] = make(scenario, agents)
    got = record(envs[key], seed)
    with np.load(DATA) as data:
        want = {name: data[f"{case_key(scenario, agents, seed)}/{name}"] for name in got}
    assert want["substeps"].shape == got["substeps"].shape, "the episode ends at another step"
    for name in got:
        np.testing.assert_allclose(got[name], want[name], rtol=0, atol=1e-9, err_msg=name)
