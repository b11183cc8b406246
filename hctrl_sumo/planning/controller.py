"""The ``Controller`` protocol: the whole contract of a member of the controller bank, a user's own included.

As nuPlan's ``AbstractPlanner`` is for its planners, a handful of methods make a controller:

- ``name`` (str): the member's name; the bank sets it from the spec's ``name`` before :meth:`Controller.initialize`.
- ``initialize(setup)``: once, before the first episode, with the bank's vehicle, step, horizon and the member's
  reference speed (:class:`MemberSetup`).
- ``reset()``: a new episode starts: forget the previous plan.
- ``act(scene, warm_start=None, u_prev=None) -> ControlOutput``: every 0.1 s, plan from ``scene`` and return the
  control to apply now, the plan (H+1, 4) and whether the controller failed (``ok``). ``warm_start`` is the plan
  of whichever member drove last, shifted one step, (H, 2) controls (or None); ``u_prev`` the control applied at
  the last step.
- ``memory()`` / ``recall(memory)``: what one plan leaves to the next, and going back to it: the env lets every
  member plan from the same state (for the observation's plan features and the action mask) and then puts back
  what each carried, so that looking leaves no trace.

A controller is found by the bank spec: ``class = "package.module:Class"`` in a ``[[bank.member]]`` table, or
``kind = "NAME"`` where an installed package registers ``NAME`` in the entry-point group
``hctrl_sumo.controllers``. The member's ``[bank.member.params]`` table is passed to the class as keyword
arguments. :class:`BaseController` gives ``initialize``, ``reset``, ``memory`` and ``recall`` for a controller that
carries nothing between plans, and :meth:`BaseController.first_step_failure`, the bank's own judgement of a plan
(the ego's body overlapping an obstacle's predicted body, or a road edge, at the plan's first step).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hctrl_sumo.errors import ControllerError
from hctrl_sumo.planning.failure import first_step_failure
from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.vehicle.bicycle import VehicleParams

ENTRY_POINT_GROUP = "hctrl_sumo.controllers"


@dataclass(frozen=True)
class MemberSetup:
    """What a member is told once (:meth:`Controller.initialize`).

    :param name: the member's name in the bank. :param vehicle: the ego car's parameters.
    :param dt: control step [s]. :param horizon: plan length [steps] (the plan has ``horizon + 1`` states).
    :param v_ref: the member's reference speed [m/s], or None where its spec gives none.
    :param weights, barrier, safety, solver: the member's planning parameters (the shared ones with its
        overrides), for a controller that wants them.
    """

    name: str
    vehicle: VehicleParams
    dt: float
    horizon: int
    v_ref: float | None
    weights: CostWeights
    barrier: BarrierParams
    safety: SafetyParams
    solver: SolverParams


@runtime_checkable
class Controller(Protocol):
    """A member of the controller bank (see the module docstring for the contract)."""

    name: str

    def initialize(self, setup: MemberSetup) -> None:
        """Called once, before the first episode."""

    def reset(self) -> None:
        """Forget the previous plan and control (a new episode)."""

    def memory(self) -> Any:
        """What the controller carries from one plan to the next, for :meth:`recall`."""

    def recall(self, memory: Any) -> None:
        """Go back to a :meth:`memory`: a plan made between the two leaves no trace."""

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        """Plan from ``scene`` and return the action to apply now with the plan it comes from."""


class BaseController:
    """What most controllers share: keeps the :class:`MemberSetup`, carries nothing between plans; a subclass
    writes :meth:`act`."""

    name = ""
    setup: MemberSetup

    def initialize(self, setup: MemberSetup) -> None:
        self.setup = setup

    def reset(self) -> None:
        pass

    def memory(self) -> Any:
        return None

    def recall(self, memory: Any) -> None:
        pass

    def first_step_failure(self, scene: Scene, plan: np.ndarray) -> str | None:
        """Why ``plan`` (H+1, 4) breaks a physical constraint at its first step (the bank's own rule), or None."""
        return first_step_failure(scene, plan, self.setup.vehicle, self.setup.dt, self.setup.solver.predictor)

    def act(self, scene: Scene, warm_start: np.ndarray | None = None,
            u_prev: np.ndarray | None = None) -> ControlOutput:
        raise NotImplementedError(f"{type(self).__name__}.act: a controller plans in act()")


def installed_controllers() -> dict[str, str]:
    """The controllers installed packages register: entry-point name -> ``module:Class``."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def class_from_path(path: str) -> type:
    """The class ``path`` names: ``package.module:Class`` (or ``package.module.Class``).

    :raises ControllerError: a malformed path, a module that does not import, no such attribute, not a class.
    """
    module_name, sep, attr = path.partition(":")
    if not sep:
        module_name, _, attr = path.rpartition(".")
    if not module_name or not attr:
        raise ControllerError(f"class path {path!r}: expected 'package.module:Class'")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # the user's module: whatever stops its import is the cause to name
        raise ControllerError(f"class path {path!r}: module {module_name!r} does not import "
                                  f"({type(exc).__name__}: {exc})") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerError(f"class path {path!r}: module {module_name!r} has no {attr!r}")
        obj = getattr(obj, part)
    if not inspect.isclass(obj):
        raise ControllerError(f"class path {path!r}: {attr!r} is not a class")
    return obj


def build_controller(cls: type, params: dict[str, Any], setup: MemberSetup) -> Controller:
    """An instance of a user's controller class, built with ``params``, named and initialised, checked against
    the protocol.

    :raises ControllerError: the class refuses its parameters, or lacks a method of the protocol.
    """
    try:
        controller = cls(**params)
    except Exception as exc:  # the user's constructor: its own message says what is wrong with the parameters
        raise ControllerError(f"{cls.__module__}:{cls.__qualname__}({', '.join(params)}) failed: "
                                  f"{type(exc).__name__}: {exc}") from None
    missing = [m for m in ("initialize", "reset", "memory", "recall", "act") if not callable(getattr(controller, m,
                                                                                                     None))]
    if missing:
        raise ControllerError(f"{cls.__module__}:{cls.__qualname__} is not a Controller: no method "
                                  f"{', '.join(missing)} (see hctrl_sumo.planning.controller)")
    try:
        inspect.signature(controller.act).bind(None, warm_start=None, u_prev=None)
    except TypeError:
        raise ControllerError(f"{cls.__module__}:{cls.__qualname__}.act does not take (scene, warm_start=None, "
                                  "u_prev=None)") from None
    controller.name = setup.name
    controller.initialize(setup)
    return controller


def checked_output(out: object, member: str, horizon: int) -> ControlOutput:
    """A user's controller's answer, checked: a :class:`ControlOutput` with a finite (2,) action and a finite
    (horizon+1, 4) plan.

    :raises ControllerError: anything else, naming the member.
    """
    if not isinstance(out, ControlOutput):
        raise ControllerError(f"controller {member!r}: act returned {type(out).__name__}, not a ControlOutput")
    action, plan = np.asarray(out.action, dtype=np.float64), np.asarray(out.plan, dtype=np.float64)
    if action.shape != (2,) or not np.isfinite(action).all():
        raise ControllerError(f"controller {member!r}: action must be 2 finite values, got {out.action!r}")
    if plan.shape != (horizon + 1, 4) or not np.isfinite(plan).all():
        raise ControllerError(f"controller {member!r}: plan must be {horizon + 1} finite states (x, y, v, "
                                  f"heading), got shape {plan.shape}")
    return out
