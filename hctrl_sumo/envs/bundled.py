"""The bundled scenarios as environments of their own, so that a user's config cannot lose the scenario."""

from __future__ import annotations

from highway_env import utils

from hctrl_sumo.envs.coordinator import CoordinatorEnv


class IntersectionEnv(CoordinatorEnv):
    """The coordinator environment on the bundled four-leg intersection (``scenarios/intersection.toml``)."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        utils.update_config(config, {"scenario": "intersection"})
        return config


class RoundaboutEnv(CoordinatorEnv):
    """The coordinator environment on the bundled single-lane roundabout (``scenarios/roundabout.toml``)."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        utils.update_config(config, {"scenario": "roundabout"})
        return config
