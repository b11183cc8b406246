"""What training maximises, for the policies of one evaluation: the discount of the return reported beside the
undiscounted one.

A model is measured at the gamma it was trained with, which stable-baselines3 saves in the model's file (its
``data``, from the run spec's ``gamma``). Every other policy, and the reference it is paired with, is measured at
the models' gamma where the evaluation's models agree on one, else (no model, or models of different gammas) at
the default run spec's: the objective a coordinator trained on these episodes would maximise.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hctrl_sumo.agents.policies import ModelPolicy
from hctrl_sumo.agents.runspec import RunSpec


def model_gamma(path: str | Path) -> float:
    """The discount per coordinator step a stable-baselines3 model file was trained with."""
    data = Path(path).read_bytes()
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            return float(json.loads(archive.read("data"))["gamma"])
    except (zipfile.BadZipFile, KeyError, ValueError):  # not plainly a model: stable-baselines3's reader decides
        from stable_baselines3.common.save_util import load_from_zip_file

        saved, _, _ = load_from_zip_file(io.BytesIO(data), print_system_info=False)
        return float(saved["gamma"])


def evaluation_gammas(policies: Mapping[str, Any]) -> dict[str, float]:
    """Each policy's discount per coordinator step (see the module docstring), by name."""
    own = {name: model_gamma(p.path) for name, p in policies.items() if isinstance(p, ModelPolicy)}
    shared = set(own.values())
    rest = shared.pop() if len(shared) == 1 else RunSpec().gamma
    return {name: own.get(name, rest) for name in policies}


def common_gamma(gammas: Mapping[str, float]) -> float | None:
    """The one gamma of ``gammas`` where they all agree, else None."""
    values = set(gammas.values())
    return values.pop() if len(values) == 1 else None
