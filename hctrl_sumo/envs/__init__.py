"""The coordinator environment and its gymnasium registration.

Importing this package registers ``hctrl/Intersection-v0`` and ``hctrl/Roundabout-v0`` (bundled data) and
``hctrl/INTERACTION-v0`` (``dataset_dir`` and ``scenario`` from the config).
"""

from gymnasium.envs.registration import register, registry

ENTRY_POINT = "hctrl_sumo.envs.coordinator:CoordinatorEnv"
ENV_IDS = {
    "hctrl/Intersection-v0": {"scenario": "intersection"},
    "hctrl/Roundabout-v0": {"scenario": "roundabout"},
    "hctrl/INTERACTION-v0": {},
}

for _id, _config in ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point=ENTRY_POINT, kwargs={"config": dict(_config)} if _config else {})
