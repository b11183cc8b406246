"""The coordinator's action: the index of the controller that drives for the next ``p`` steps."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.action import ActionType
from highway_env.vehicle.kinematics import Vehicle

if TYPE_CHECKING:
    from hctrl_sumo.envs.coordinator import CoordinatorEnv


class ControllerAction(ActionType):
    """``Discrete(n)`` over the environment's controller bank; ``act`` selects the controller."""

    def __init__(self, env: CoordinatorEnv, **kwargs: Any) -> None:
        super().__init__(env)
        self.selected = 0

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(len(self.env.bank))

    @property
    def vehicle_class(self) -> type[Vehicle]:
        return Vehicle

    def act(self, action: int | np.integer | np.ndarray) -> None:
        index = int(np.asarray(action).reshape(()))
        if not 0 <= index < len(self.env.bank):
            raise ValueError(f"action {index} is not a controller index (0..{len(self.env.bank) - 1})")
        self.selected = index

    def get_available_actions(self) -> list[int]:
        return list(range(len(self.env.bank)))
