"""The coordinator environment (highway-env style, over SUMO), its config and its gymnasium registration.

Importing this package registers ``hctrl/Intersection-v0`` and ``hctrl/Roundabout-v0`` (bundled data) and
``hctrl/INTERACTION-v0`` (``dataset_dir`` and ``scenario`` from the config).

May import: ``planning``, ``sim``, ``maps``, ``dataset``, ``vehicle``, and ``errors``, ``fileio``, ``paths``,
``spec``; not ``agents`` or ``eval``.
"""

from gymnasium.envs.registration import register, registry

ENV_IDS = {
    "hctrl/Intersection-v0": "hctrl_sumo.envs.bundled:IntersectionEnv",
    "hctrl/Roundabout-v0": "hctrl_sumo.envs.bundled:RoundaboutEnv",
    "hctrl/INTERACTION-v0": "hctrl_sumo.envs.coordinator:CoordinatorEnv",
}

for _id, _entry_point in ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry_point)
