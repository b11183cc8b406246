"""hctrl-sumo: safe hierarchical behaviour planning (H-CtRL) in recorded traffic, on SUMO.

Importing the package registers its gymnasium ids (``hctrl/Intersection-v0``, ``hctrl/Roundabout-v0``,
``hctrl/INTERACTION-v0``), as ``import highway_env`` registers highway-env's: ``gymnasium.make`` then knows them.
"""

__version__ = "0.1.0"

from hctrl_sumo import numeric as _numeric  # noqa: E402  (before anything loads numpy)

_numeric.hold_numpy()

from hctrl_sumo import envs as _envs  # noqa: E402,F401  (registration only: entry points load on make)
