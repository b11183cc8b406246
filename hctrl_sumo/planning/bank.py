"""The controller bank: a list of low-level controllers behind one interface, loaded from a TOML spec.

``controllers/cilqr9.toml`` holds the paper's nine CILQR planners (v_ref 0, 2, ..., 9 m/s) sharing the horizon,
weights, barriers, margins and vehicle limits. The bank warm-starts whichever controller is asked to act from
the last plan of the controller that drove last (shifted one step), so switching never starts cold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import overload

import numpy as np

from hctrl_sumo.errors import SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning.cilqr import CilqrController, shift_controls
from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.scene import Controller, ControlOutput, Scene
from hctrl_sumo.spec import load_spec
from hctrl_sumo.vehicle.bicycle import VehicleParams

PLANNERS = ("cilqr", "ipopt")


@dataclass(frozen=True)
class BankSpec:
    """A controller bank (the ``[bank]`` table of a ``controllers/*.toml`` file)."""

    planner: str = field(metadata={"choices": PLANNERS, "doc": "solver of every member: cilqr or ipopt"})
    dt: float = field(metadata={"positive": True, "doc": "replanning step and model step [s]"})
    horizon: int = field(metadata={"positive": True, "doc": "plan length [steps]"})
    v_refs: tuple[float, ...] = field(metadata={"non_empty": True, "non_negative": True,
                                                "doc": "reference speed of each member, in order [m/s]"})
    vehicle: VehicleParams
    weights: CostWeights
    barrier: BarrierParams
    safety: SafetyParams
    solver: SolverParams


def make_controller(spec: BankSpec, v_ref: float) -> Controller:
    """One member of the bank with reference speed ``v_ref`` [m/s]."""
    if spec.planner == "ipopt":
        try:  # casadi is an extra, imported only when asked for
            from hctrl_sumo.planning.mpc_ipopt import IpoptController
        except ModuleNotFoundError as exc:
            raise SpecError(f"planner = \"ipopt\" needs {exc.name} (pip install 'hctrl-sumo[ipopt]')") from None

        return IpoptController(v_ref, spec.vehicle, spec.weights, spec.barrier, spec.safety, spec.solver, spec.dt,
                               spec.horizon)
    return CilqrController(v_ref, spec.vehicle, spec.weights, spec.barrier, spec.safety, spec.solver, spec.dt,
                           spec.horizon)


class ControllerBank(Sequence[Controller]):
    """The controllers of a spec, indexed as the coordinator's discrete actions.

    :param spec: the loaded spec.
    :param controllers: members (default: one per ``spec.v_refs``, of ``spec.planner``).
    """

    def __init__(self, spec: BankSpec, controllers: Sequence[Controller] | None = None):
        self.spec = spec
        self._controllers = list(controllers) if controllers is not None else [
            make_controller(spec, v) for v in spec.v_refs]
        self._last_controls: np.ndarray | None = None
        self._last_action = np.zeros(2)
        self.last_index: int | None = None

    @property
    def vehicle(self) -> VehicleParams:
        return self.spec.vehicle

    @property
    def dt(self) -> float:
        return self.spec.dt

    @property
    def horizon(self) -> int:
        return self.spec.horizon

    @property
    def names(self) -> list[str]:
        return [c.name for c in self._controllers]

    def __len__(self) -> int:
        return len(self._controllers)

    @overload
    def __getitem__(self, index: int) -> Controller: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[Controller]: ...

    def __getitem__(self, index: int | slice) -> Controller | Sequence[Controller]:
        return self._controllers[index]

    def reset(self) -> None:
        """Reset every member and forget the last plan (a new episode)."""
        for c in self._controllers:
            c.reset()
        self._last_controls = None
        self._last_action = np.zeros(2)
        self.last_index = None

    def act(self, index: int, scene: Scene) -> ControlOutput:
        """Let member ``index`` plan from ``scene``, warm-started from the last plan of whichever member drove
        last (shifted one step) and told the control applied last, and return its output (:meth:`plan`, then
        :meth:`commit`)."""
        out = self.plan(index, scene)
        self.commit(index, out)
        return out

    def plan(self, index: int, scene: Scene) -> ControlOutput:
        """Member ``index``'s plan from ``scene``, warm-started as :meth:`act` would; the bank does not take it as
        driven until :meth:`commit`, so every member can plan from the same state (the member itself keeps its
        plan as its own warm start and barrier scales, as after :meth:`act`)."""
        if not 0 <= index < len(self._controllers):
            raise IndexError(f"controller index {index} out of range 0..{len(self._controllers) - 1}")
        warm = None if self._last_controls is None else shift_controls(self._last_controls, self.horizon)
        return self._controllers[index].act(scene, warm_start=warm, u_prev=self._last_action)

    def commit(self, index: int, out: ControlOutput) -> None:
        """Take member ``index``'s plan ``out`` (from :meth:`plan`) as the one driven: the next plan of any member
        starts from it."""
        if out.ok and out.controls is not None:
            self._last_controls = out.controls
        else:
            self._last_controls = None
        self._last_action = np.asarray(out.action, dtype=np.float64).copy()
        self.last_index = index


def resolve_bank_path(path: str | Path) -> Path:
    """A bank spec file: ``path`` itself, else ``controllers/<path>.toml`` of the bundled data."""
    p = Path(path)
    if p.is_file():
        return p
    bundled = CONTROLLERS_DIR / f"{p.name}.toml" if p.suffix == "" else CONTROLLERS_DIR / p.name
    if p.parent == Path(".") and bundled.is_file():
        return bundled
    return p


def load_spec_file(path: str | Path) -> BankSpec:
    """Load and validate a bank spec (:class:`~hctrl_sumo.errors.SpecError` naming the file and key)."""
    return load_spec(BankSpec, resolve_bank_path(path), table="bank", error=SpecError)


def load_bank(path: str | Path) -> ControllerBank:
    """Load a controller bank from a TOML spec file, or a bundled one by name (e.g. ``"cilqr9"``)."""
    return ControllerBank(load_spec_file(path))
