"""The controller bank: a list of low-level controllers behind one interface (:mod:`~hctrl_sumo.planning.controller`),
loaded from a TOML spec.

A spec's ``[bank]`` table holds what the members share (step, horizon, vehicle, weights, barriers, margins,
solver); its members are either ``v_refs`` (one ``planner`` per reference speed: ``controllers/cilqr9.toml``, the
paper's nine CILQR planners, 0, 2, ..., 9 m/s) or ``[[bank.member]]`` tables, in order, each with a ``name`` and

- ``kind``: ``cilqr`` or ``ipopt`` (the planning problem of :mod:`~hctrl_sumo.planning.params`), ``idm``
  (:mod:`~hctrl_sumo.planning.idm`), ``sumo`` (SUMO's driver, :mod:`~hctrl_sumo.planning.sumo_member`), or the name
  an installed package registers in the entry-point group ``hctrl_sumo.controllers``;
- or ``class = "package.module:Class"``: a user's controller (no ``kind``);
- and any of ``v_ref`` (reference speed [m/s]), ``horizon`` [steps], ``[bank.member.weights]``,
  ``[bank.member.barrier]`` and ``[bank.member.safety]`` (each key of the shared table it names, e.g. ``time_gap``)
  overriding the shared values for that member, and ``[bank.member.params]``: the IDM's parameters
  (:class:`~hctrl_sumo.planning.idm.IdmParams`) or the keyword arguments of a user's class.

The bank warm-starts whichever member is asked to act from the last plan of the member that drove last (shifted
one step), so switching never starts cold.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

from hctrl_sumo.errors import ControllerError, SpecError
from hctrl_sumo.paths import CONTROLLERS_DIR
from hctrl_sumo.planning.cilqr import CilqrController, group_key, plan_group, shift_controls
from hctrl_sumo.planning.controller import (Controller, MemberSetup, build_controller, checked_output,
                                            class_from_path, installed_controllers)
from hctrl_sumo.planning.idm import IdmController, IdmParams
from hctrl_sumo.planning.params import BarrierParams, CostWeights, SafetyParams, SolverParams
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.planning.sumo_member import SumoMember
from hctrl_sumo.spec import from_dict, read_toml
from hctrl_sumo.vehicle.bicycle import VehicleParams

PLANNERS = ("cilqr", "ipopt")
KINDS = (*PLANNERS, "idm", "sumo")
"""The kinds of member the package has; an installed package's entry points add theirs."""
OVERRIDES = {"weights": CostWeights, "barrier": BarrierParams, "safety": SafetyParams}
"""The shared tables a member may override key by key."""
NAME = re.compile(r"[A-Za-z0-9_.:+-]+")


@dataclass(frozen=True)
class BankSpec:
    """What a bank's members share (the ``[bank]`` table of a ``controllers/*.toml`` file)."""

    dt: float = field(metadata={"positive": True, "doc": "replanning step and model step [s]"})
    horizon: int = field(metadata={"positive": True, "doc": "plan length [steps]"})
    vehicle: VehicleParams
    weights: CostWeights
    barrier: BarrierParams
    safety: SafetyParams
    solver: SolverParams
    planner: str = field(default="cilqr", metadata={"choices": PLANNERS,
                                                    "doc": "solver of the members v_refs makes: cilqr or ipopt"})
    v_refs: tuple[float, ...] = field(default=(), metadata={
        "non_negative": True, "doc": "one member of planner per reference speed, in order [m/s] (or "
                                     "[[bank.member]] tables); after loading, every member's (nan: none)"})


@dataclass(frozen=True)
class MemberTable:
    """The plain keys of a ``[[bank.member]]`` table."""

    name: str = field(metadata={"doc": "the member's name (fixed:NAME, the journals, the model's bank)"})
    kind: str | None = field(default=None, metadata={"doc": "cilqr, ipopt, idm, sumo or an installed name"})
    class_path: str | None = field(default=None, metadata={"doc": "package.module:Class of a user's controller"})
    v_ref: float | None = field(default=None, metadata={"non_negative": True, "doc": "reference speed [m/s]"})
    horizon: int | None = field(default=None, metadata={"positive": True, "doc": "plan length [steps]"})


@dataclass(frozen=True)
class MemberSpec:
    """One member as loaded: the shared values with its own over them.

    :param kind: a :data:`KINDS` entry, or ``class`` for a user's class (``target``, a class path).
    """

    name: str
    kind: str
    v_ref: float | None
    horizon: int
    weights: CostWeights
    barrier: BarrierParams
    safety: SafetyParams
    params: dict[str, Any] = field(default_factory=dict)
    target: str | None = None


def _member(spec: BankSpec, raw: object, where: str) -> MemberSpec:
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a [[bank.member]] table, got {raw!r}")
    data = dict(raw)
    if "class_path" in data:
        raise SpecError(f"{where}: unknown key 'class_path' (a user's controller is class = \"package.module:Class\")")
    if "class" in data:
        data["class_path"] = data.pop("class")
    tables = {key: data.pop(key) for key in (*OVERRIDES, "params") if key in data}
    plain = from_dict(MemberTable, data, where, SpecError)
    where = f"{where} ({plain.name!r})"
    if not NAME.fullmatch(plain.name):
        raise SpecError(f"{where}: name: expected letters, digits and _ . : + - only, got {plain.name!r}")
    if (plain.kind is None) == (plain.class_path is None):
        raise SpecError(f"{where}: expected either kind or class, not {'both' if plain.kind else 'neither'}")
    for key, value in tables.items():
        if not isinstance(value, dict):
            raise SpecError(f"{where}: {key}: expected a table, got {value!r}")
    merged = {key: from_dict(cls, {**dataclasses.asdict(getattr(spec, key)), **tables.get(key, {})},
                             f"{where}.{key}", SpecError) for key, cls in OVERRIDES.items()}
    kind, target = plain.kind or "class", plain.class_path
    if kind not in (*KINDS, "class"):
        installed = installed_controllers()
        if kind not in installed:
            known = ", ".join([*KINDS, *sorted(installed)])
            raise SpecError(f"{where}: kind: unknown kind {kind!r} (expected one of {known}, or class = "
                            "\"package.module:Class\"; installed packages add theirs in the entry-point group "
                            "hctrl_sumo.controllers)")
        kind, target = "class", installed[kind]
    if kind in (*PLANNERS, "idm") and plain.v_ref is None:
        raise SpecError(f"{where}: v_ref: missing required key (a {kind} member needs a reference speed)")
    params = tables.get("params", {})
    if kind in (*PLANNERS, "sumo") and params:
        raise SpecError(f"{where}: params: a {kind} member takes none (its values are the shared tables')")
    if kind == "idm":
        from_dict(IdmParams, params, f"{where}.params", SpecError)
    return MemberSpec(plain.name, kind, plain.v_ref, plain.horizon or spec.horizon, merged["weights"],
                      merged["barrier"], merged["safety"], params, target)


def load_members(path: str | Path) -> tuple[BankSpec, tuple[MemberSpec, ...]]:
    """Load and validate a bank spec: the shared values and the members, in order.

    :raises SpecError: a malformed file, table or key, an unknown kind, two members of one name; one line naming
        the file, the member and the cause.
    """
    p = resolve_bank_path(path)
    data = read_toml(p, SpecError)
    if not isinstance(data.get("bank"), dict):
        raise SpecError(f"{p}: missing table [bank]")
    extra = sorted(set(data) - {"bank"})
    if extra:
        raise SpecError(f"{p}: unknown key {extra[0]!r} (expected only [bank])")
    table = dict(data["bank"])
    raw_members = table.pop("member", None)
    spec = from_dict(BankSpec, table, f"{p}: bank", SpecError)
    if raw_members is None:
        if not spec.v_refs:
            raise SpecError(f"{p}: bank: no members (expected v_refs or [[bank.member]] tables)")
        members = tuple(MemberSpec(f"{spec.planner}:{v:g}", spec.planner, v, spec.horizon, spec.weights,
                                   spec.barrier, spec.safety) for v in spec.v_refs)
    else:
        if "v_refs" in table or "planner" in table:
            raise SpecError(f"{p}: bank: expected either v_refs (with planner) or [[bank.member]] tables, not both")
        if not isinstance(raw_members, list) or not raw_members:
            raise SpecError(f"{p}: bank.member: expected [[bank.member]] tables, got {raw_members!r}")
        members = tuple(_member(spec, raw, f"{p}: bank.member[{k}]") for k, raw in enumerate(raw_members))
    names = [m.name for m in members]
    twice = next((n for k, n in enumerate(names) if n in names[:k]), None)
    if twice is not None:
        raise SpecError(f"{p}: bank.member: two members named {twice!r}")
    v_refs = tuple(math.nan if m.v_ref is None else float(m.v_ref) for m in members)
    return dataclasses.replace(spec, v_refs=v_refs), members


def member_setup(spec: BankSpec, member: MemberSpec) -> MemberSetup:
    """What member ``member`` of ``spec`` is told at :meth:`~hctrl_sumo.planning.controller.Controller.initialize`."""
    return MemberSetup(member.name, spec.vehicle, spec.dt, member.horizon, member.v_ref, member.weights,
                       member.barrier, member.safety, spec.solver)


def make_member(spec: BankSpec, member: MemberSpec) -> Controller:
    """The controller of ``member``.

    :raises SpecError: the ipopt extra is missing; :raises ControllerError: a user's class that does not import,
        refuses its parameters or is not a Controller.
    """
    args = (spec.vehicle, member.weights, member.barrier, member.safety, spec.solver, spec.dt, member.horizon)
    if member.kind == "cilqr":
        return CilqrController(member.v_ref, *args, name=member.name)
    if member.kind == "ipopt":
        try:  # casadi is an extra, imported only when asked for
            from hctrl_sumo.planning.mpc_ipopt import IpoptController
        except ModuleNotFoundError as exc:
            raise SpecError(f"planner = \"ipopt\" needs {exc.name} (pip install 'hctrl-sumo[ipopt]')") from None
        return IpoptController(member.v_ref, *args, name=member.name)
    built: Controller
    if member.kind == "idm":
        built = IdmController(from_dict(IdmParams, member.params, member.name, SpecError))
    elif member.kind == "sumo":
        built = SumoMember()
    else:
        return build_controller(class_from_path(str(member.target)), member.params, member_setup(spec, member))
    built.name = member.name
    built.initialize(member_setup(spec, member))
    return built


def make_controller(spec: BankSpec, v_ref: float) -> Controller:
    """A member of ``spec.planner`` with reference speed ``v_ref`` [m/s] and the shared values."""
    member = MemberSpec(f"{spec.planner}:{v_ref:g}", spec.planner, v_ref, spec.horizon, spec.weights, spec.barrier,
                        spec.safety)
    return make_member(spec, member)


def bank_digest(spec: BankSpec, members: Sequence[MemberSpec]) -> str:
    """``sha256:`` of the members and every value they plan with: two banks that drive alike have one digest,
    however their files are written."""
    body = {"shared": dataclasses.asdict(dataclasses.replace(spec, v_refs=(), planner="")),
            "members": [dataclasses.asdict(m) for m in members]}
    return "sha256:" + hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def bank_record(path: str | Path) -> dict[str, Any]:
    """What a model records of the bank it is trained with: its members' names and :func:`bank_digest`."""
    spec, members = load_members(path)
    return {"names": [m.name for m in members], "digest": bank_digest(spec, members)}


def _fit(plan: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """A member's plan brought to the bank's ``horizon``: cut, or held at its last speed and heading."""
    if len(plan) >= horizon + 1:
        return plan[:horizon + 1]
    last = plan[-1]
    k = np.arange(1, horizon + 2 - len(plan))[:, None] * dt * last[2]
    tail = np.column_stack([last[0] + k[:, 0] * math.cos(last[3]), last[1] + k[:, 0] * math.sin(last[3]),
                            np.full(len(k), last[2]), np.full(len(k), last[3])])
    return np.vstack([plan, tail])


class ControllerBank(Sequence[Controller]):
    """The members of a spec, indexed as the coordinator's discrete actions.

    :param spec: the shared values. :param members: the members' specs (default: one ``spec.planner`` per
        ``spec.v_refs``). :param controllers: the members' controllers (default: made from ``members``).
    """

    def __init__(self, spec: BankSpec, members: Sequence[MemberSpec] | None = None,
                 controllers: Sequence[Controller] | None = None):
        self.spec = spec
        self.members = tuple(members) if members is not None else tuple(
            MemberSpec(f"{spec.planner}:{v:g}", spec.planner, v, spec.horizon, spec.weights, spec.barrier,
                       spec.safety) for v in spec.v_refs)
        self._controllers = list(controllers) if controllers is not None else [
            make_member(spec, m) for m in self.members]
        # a user's controller's answers are checked, and every plan brought to the bank's horizon
        self._checked = [m.kind == "class" for m in self.members]
        self._fitted = [m.horizon != spec.horizon for m in self.members]
        self.in_sumo = [bool(getattr(c, "drives_in_sumo", False)) for c in self._controllers]
        """Which members SUMO's driver drives (the environment hands it the ego for their steps)."""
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

    @property
    def v_refs(self) -> tuple[float, ...]:
        """Each member's reference speed [m/s], nan where it has none."""
        return tuple(math.nan if m.v_ref is None else float(m.v_ref) for m in self.members)

    @property
    def digest(self) -> str:
        """:func:`bank_digest` of this bank."""
        return bank_digest(self.spec, self.members)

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
        plan as its own warm start and barrier scales, as after :meth:`act`).

        :raises ControllerError: a user's controller that answers with something else than its contract says.
        """
        if not 0 <= index < len(self._controllers):
            raise IndexError(f"controller index {index} out of range 0..{len(self._controllers) - 1}")
        warm = None if self._last_controls is None else shift_controls(self._last_controls, self.horizon)
        out = self._controllers[index].act(scene, warm_start=warm, u_prev=self._last_action)
        if self._checked[index]:
            out = checked_output(out, self.members[index].name, self.members[index].horizon)
        if self._fitted[index]:
            out = dataclasses.replace(out, plan=_fit(np.asarray(out.plan, dtype=np.float64), self.horizon, self.dt))
        return out

    def plan_all(self, scene: Scene) -> list[ControlOutput]:
        """Every member's :meth:`plan` from ``scene``, in member order. CILQR members that share a problem
        (:func:`~hctrl_sumo.planning.cilqr.group_key`) plan in one compiled call
        (:func:`~hctrl_sumo.planning.cilqr.plan_group`), with the same answers as one by one; the others in turn."""
        warm = None if self._last_controls is None else shift_controls(self._last_controls, self.horizon)
        groups: dict[tuple, list[int]] = {}
        for k, c in enumerate(self._controllers):
            if (type(c) is CilqrController and not self._checked[k] and not self._fitted[k]
                    and (warm is not None or c.last_controls is None)):
                groups.setdefault(group_key(c), []).append(k)
        outputs: list[ControlOutput | None] = [None] * len(self._controllers)
        for members in groups.values():
            if len(members) > 1:
                group = [self._controllers[k] for k in members]
                for k, out in zip(members, plan_group(group, scene, warm, self._last_action)):  # type: ignore[arg-type]
                    outputs[k] = out
        return [self.plan(k, scene) if out is None else out for k, out in enumerate(outputs)]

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
    """Load and validate a bank spec's shared values (:class:`~hctrl_sumo.errors.SpecError` naming the file and
    key); ``v_refs`` holds every member's reference speed."""
    return load_members(path)[0]


def load_bank(path: str | Path) -> ControllerBank:
    """Load a controller bank from a TOML spec file, or a bundled one by name (e.g. ``"cilqr9"``).

    :raises SpecError: a malformed spec; a user's controller that does not import, refuses its parameters or is
        not a Controller, named by file and member.
    """
    spec, members = load_members(path)
    controllers = []
    for k, member in enumerate(members):
        try:
            controllers.append(make_member(spec, member))
        except ControllerError as exc:
            raise SpecError(f"{resolve_bank_path(path)}: bank.member[{k}] ({member.name!r}): {exc}") from None
    return ControllerBank(spec, members, controllers)
