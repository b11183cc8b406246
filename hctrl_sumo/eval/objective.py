"""What training maximises, for the policies of one evaluation: the discount of the return reported beside the
undiscounted one.

A model is measured at the gamma it was trained with, which stable-baselines3 saves in the model's file (its
``data``, from the run spec's ``gamma``; read with the model's spaces, the ``gamma`` of
:class:`~hctrl_sumo.agents.policies.ModelPolicy`). Every other policy, and the reference it is paired with, is
measured at the models' gamma where the evaluation's models agree on one, else (no model, or models of different
gammas) at the default run spec's: the objective a coordinator trained on these episodes would maximise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hctrl_sumo.agents.policies import ModelPolicy
from hctrl_sumo.agents.runspec import RunSpec


def evaluation_gammas(policies: Mapping[str, Any]) -> dict[str, float]:
    """Each policy's discount per coordinator step (see the module docstring), by name."""
    own = {name: p.gamma for name, p in policies.items() if isinstance(p, ModelPolicy) and p.gamma is not None}
    shared = set(own.values())
    rest = shared.pop() if len(shared) == 1 else RunSpec().gamma
    return {name: own.get(name, rest) for name in policies}


def common_gamma(gammas: Mapping[str, float]) -> float | None:
    """The one gamma of ``gammas`` where they all agree, else None."""
    values = set(gammas.values())
    return values.pop() if len(values) == 1 else None
