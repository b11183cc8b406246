"""Coordinator policies with one interface: ``reset(seed)`` at each episode start, ``predict(obs, info) -> action``.

Policy names as written on the command line:

- ``hctrl:PATH``  a trained stable-baselines3 model (``model.zip``), greedy;
- ``hctrl+MODE:PATH``  the same model, greedy among the controllers the env's action mask leaves (:data:`MODES`):
                  every controller plans from the current state at each coordinator step, and those whose plan
                  fails (``failure``) or, as planned, closes its gap to an obstacle or leaves the road (``plan``)
                  are not chosen;
- ``cilqr:K``     the bank's controller with reference speed K m/s, alone;
- ``cilqr+MODE:K`` the controller with reference speed K m/s while the env's action mask (:data:`MODES`) leaves it,
                  else the one the mask leaves whose reference speed is nearest K (the slower of two as near): a
                  fixed controller with the mask's rule-based fallback, the anchor a masked coordinator must beat;
- ``cilqr:all``   every controller of the bank, each alone (``cilqr:K`` for each K of the bank, in bank order; in a
                  bank of other members than one planner per reference speed, ``fixed:NAME`` for each member);
- ``fixed:NAME``  the bank's member named NAME (its ``[[bank.member]]`` name, e.g. ``fixed:idm``), alone;
- ``fixed:K``     the bank's K-th member (from 0), alone;
- ``random``      a uniformly drawn controller at every coordinator step;
- ``sumo``        the ego driven by SUMO's default driver models: the env drives (config ``ego_driver = "sumo"``)
                  and the action is ignored.

A policy may need the environment configured its own way: its ``env_config`` holds those overrides.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import pickle
import threading
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from hctrl_sumo.errors import PolicyError
from hctrl_sumo.fileio import check_input, os_reason


@runtime_checkable
class Policy(Protocol):
    """What evaluation needs of a policy."""

    env_config: Mapping[str, Any]

    def reset(self, seed: int | None) -> None:
        """Start an episode; ``seed`` is the episode's seed (the env's reset seed)."""

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        """The action (controller index) for observation ``obs`` and the last step's (or reset's) ``info``."""


class FixedPolicy:
    """Always the same controller.

    :param action: the controller's index in the bank.
    """

    env_config: Mapping[str, Any] = {}

    def __init__(self, action: int) -> None:
        self.action = int(action)

    def reset(self, seed: int | None) -> None:
        pass

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        return self.action


class GuardedFixedPolicy:
    """A fixed controller that gives way to the nearest one the env's action mask leaves, where it rules it out.

    :param action: the controller's index in the bank.
    :param v_refs: the bank's reference speeds, by index.
    :param mode: the mask (a key of :data:`MODES`).
    """

    def __init__(self, action: int, v_refs: list[float], mode: str) -> None:
        self.action = int(action)
        self.env_config: Mapping[str, Any] = {"action": dict(MODES[mode])}
        # the controllers in the order of preference: this one, then by distance in reference speed, slower first
        self.order = sorted(range(len(v_refs)), key=lambda k: (abs(v_refs[k] - v_refs[self.action]), v_refs[k]))

    def reset(self, seed: int | None) -> None:
        pass

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        mask = info["action_mask"]
        return next(k for k in self.order if mask[k])


class RandomPolicy:
    """A uniformly drawn controller at every step, from a Generator re-seeded with each episode's seed.

    :param n_actions: size of the bank.
    """

    env_config: Mapping[str, Any] = {}

    def __init__(self, n_actions: int) -> None:
        self.n_actions = int(n_actions)
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        return int(self._rng.integers(self.n_actions))


class EnvDriverPolicy:
    """The environment drives the ego itself (e.g. SUMO's default driver); the action is ignored.

    :param env_config: the env config overrides that make the env drive, e.g. ``{"ego_driver": "sumo"}``.
    """

    def __init__(self, env_config: Mapping[str, Any]) -> None:
        self.env_config = dict(env_config)

    def reset(self, seed: int | None) -> None:
        pass

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        return 0


def _one_line(space: gym.Space) -> str:
    return " ".join(str(space).split())


class ModelPolicy:
    """A trained stable-baselines3 DQN / Double-DQN model, acting greedily.

    :param path: the model's ``.zip``.
    :param observation_space: the env's; the model's must equal it.
    :param action_space: the env's; the model's must equal it.
    :param device: torch device for inference.
    :param action: the env's ``[action]`` keys the policy needs (:data:`MODES`); with a ``mask``, the argmax of
        the Q-values is taken among the controllers ``info["action_mask"]`` leaves, else over all of them.
    :param bank: the env's bank (``names`` and ``digest``, as :func:`~hctrl_sumo.planning.bank.bank_record`); a
        model that recorded another is refused (one trained before models recorded theirs is checked by its
        spaces alone).

    ``identity`` is the file's SHA-256, so that episodes journaled for another model under the same path are
    not taken for this one's; ``gamma`` the discount it was trained with (its run spec's, saved in the file), or
    None where the file holds none.

    :raises PolicyError: a missing or unreadable file, or spaces that do not match (one line); where the file's
        spaces are sound, weights that do not load are one at its first action (:attr:`model`).
    """

    def __init__(self, path: str | Path, observation_space: gym.Space, action_space: gym.Space,
                 device: str = "cpu", action: Mapping[str, Any] | None = None,
                 bank: Mapping[str, Any] | None = None) -> None:
        self.masked = bool(action) and action.get("mask", "none") != "none"
        self.env_config: Mapping[str, Any] = {"action": dict(action)} if action else {}
        self.path, self.device = Path(path), device
        check_input(self.path, PolicyError, "model file")
        try:  # what the model is wherever it is loaded: a Ray actor on another node
            self._bytes = self.path.read_bytes()
        except OSError as exc:
            raise PolicyError(f"{self.path}: cannot be read ({os_reason(exc)})") from None
        spaces = _saved_spaces(self._bytes)
        plain = spaces is not None
        if spaces is None:  # not plainly a model: stable-baselines3's own reader says what is wrong with it
            spaces = _spaces_read_by_sb3(self.path, device)
        trained = spaces.get("bank")
        if bank and isinstance(trained, Mapping) and trained.get("digest") != bank["digest"]:
            raise PolicyError(f"{self.path}: the model was trained with the bank {_bank_line(trained)}, the "
                              f"environment has {_bank_line(bank)}")
        for what, env_space in (("observation", observation_space), ("action", action_space)):
            model_space = spaces.get(f"{what}_space")
            if model_space != env_space:
                raise PolicyError(
                    f"{self.path}: the model's {what} space {_one_line(model_space)} does not match "
                    f"the environment's {_one_line(env_space)}"
                )
        self.identity = "sha256:" + hashlib.sha256(self._bytes).hexdigest()
        self.gamma = None if spaces.get("gamma") is None else float(spaces["gamma"])
        self._model: Any = None
        self._loading = threading.Lock()
        if not plain:  # loaded here, so that whatever else is wrong with the file shows before any episode
            self.model  # noqa: B018

    @property
    def model(self) -> Any:
        """The stable-baselines3 model, loaded at its first use: torch and stable-baselines3 are imported only where
        the policy acts (a Ray actor handed its episodes), not where it is only checked.

        :raises PolicyError: its network's weights do not load (a damaged ``policy.pth``, a network of other
            shapes), naming the file and the cause.
        """
        if self._model is None:  # the lock only until it is loaded: predict runs at every coordinator step
            with self._loading:
                if self._model is None:
                    from hctrl_sumo.agents.ddqn import DoubleDQN

                    try:
                        self._model = DoubleDQN.load(io.BytesIO(self._bytes), device=self.device)
                    except _LOAD_FAILURES as exc:
                        raise PolicyError(f"{self.path}: its network's weights do not load "
                                          f"({_load_cause(exc)})") from None
        return self._model

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_model"] = state["_loading"] = None  # the file's bytes travel, the model is loaded where it acts
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._loading = threading.Lock()

    def reset(self, seed: int | None) -> None:
        pass

    def predict(self, obs: Any, info: Mapping[str, Any]) -> int:
        if not self.masked:
            action, _ = self.model.predict(obs, deterministic=True)
            return int(action)
        return int(np.argmax(np.where(info["action_mask"], self.q_values(obs), -np.inf)))

    def q_values(self, obs: Any) -> np.ndarray:
        """The model's Q-values of every controller at observation ``obs``, (n,)."""
        import torch as th

        policy = self.model.policy
        tensor, _ = policy.obs_to_tensor(obs)
        with th.no_grad():
            return policy.q_net(tensor)[0].cpu().numpy()


_LOAD_FAILURES = (RuntimeError, ValueError, KeyError, TypeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile)
"""What torch and stable-baselines3 raise on weights they cannot read or that do not fit the network."""


def _load_cause(exc: Exception) -> str:
    """The first line of a load failure that says what is wrong (torch's headline names only the network)."""
    lines = [" ".join(line.split()) for line in str(exc).splitlines() if line.strip()]
    if len(lines) > 1 and lines[0].startswith("Error(s) in loading state_dict"):
        lines = lines[1:]
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _bank_line(bank: Mapping[str, Any]) -> str:
    return f"{', '.join(map(str, bank.get('names', ())))} ({str(bank.get('digest', ''))[:19]})"


class BankIndex(dict):
    """Action index by the names the policies give a bank's controllers (reference speeds of its planners, member
    names), with the bank's :attr:`record` (``names`` and ``digest``) that a model is checked against."""

    record: Mapping[str, Any] | None = None


def _saved_spaces(data: bytes) -> dict[str, Any] | None:
    """The observation and action spaces saved in a stable-baselines3 model file's ``data`` (JSON, each space
    cloudpickled as ``:serialized:``), read without torch; ``None`` where the file is not plainly a whole model
    (not a zip, a member damaged or missing, a space that does not unpickle)."""
    import cloudpickle

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            if archive.testzip() is not None or not {"data", "policy.pth"} <= set(archive.namelist()):
                return None
            saved = json.loads(archive.read("data"))
        spaces = {key: cloudpickle.loads(base64.b64decode(saved[key][":serialized:"]))
                  for key in ("observation_space", "action_space")}
        return {**spaces, "bank": saved.get("bank"), "gamma": saved.get("gamma")}
    except Exception:  # anything unexpected: the full reader decides, and names it
        return None


def _spaces_read_by_sb3(path: Path, device: str) -> dict[str, Any]:
    """The spaces as stable-baselines3 reads them (importing torch); a file it cannot read is a PolicyError."""
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, _, _ = load_from_zip_file(path, device=device, print_system_info=False)
    except Exception as exc:  # any failure to read it means it is not a usable model
        reason = "not a zip file" if isinstance(exc.__cause__, zipfile.BadZipFile) else " ".join(str(exc).split())
        raise PolicyError(f"{path}: not a stable-baselines3 model ({reason})") from None
    return data or {}


SUMO_DRIVER_CONFIG: Mapping[str, Any] = {"ego_driver": "sumo"}
MODES: Mapping[str, Mapping[str, Any]] = {
    "failure": {"mask": "failure"},
    "plan": {"mask": "plan"},
}
"""``hctrl+MODE:PATH``'s modes -> the env's ``[action]`` keys they set."""
ALL_FIXED = "cilqr:all"
"""The policy name that stands for every fixed controller of the bank."""


def check_policy_name(name: str) -> None:
    """Check what can be checked of a policy name without the environment (syntax, the model file exists).

    :raises PolicyError: an unknown name, a malformed ``cilqr:K``, a missing model file.
    """
    kind, _, arg = name.partition(":")
    model, plus, mask = kind.partition("+")
    if model in ("hctrl", "cilqr") and plus and arg and mask not in MODES:
        what = "PATH" if model == "hctrl" else "K"
        raise PolicyError(f"policy '{name}': unknown action mask '{mask}' (expected one of "
                          f"{', '.join(f'{model}+{m}:{what}' for m in MODES)})")
    if model == "hctrl" and arg:
        check_input(arg, PolicyError, "model file")
    elif name == ALL_FIXED:
        return
    elif model == "cilqr" and arg:
        try:
            float(arg)
        except ValueError:
            raise PolicyError(f"policy '{name}': expected {kind}:<reference speed in m/s>") from None
    elif kind == "fixed" and arg:
        return
    elif name not in ("random", "sumo"):
        raise PolicyError(f"unknown policy '{name}' (expected hctrl:PATH, hctrl+MODE:PATH, cilqr:K, cilqr+MODE:K, "
                          "cilqr:all, fixed:NAME, fixed:K, random or sumo)")


def split_policy_names(names: str) -> list[str]:
    """The names of a comma-separated list, each checked with :func:`check_policy_name`.

    :raises PolicyError: an empty list, a repeated name, or a bad name.
    """
    items = [n.strip() for n in names.split(",") if n.strip()]
    if not items:
        raise PolicyError("no policies given")
    for k, n in enumerate(items):
        if n in items[:k]:
            raise PolicyError(f"policy '{n}' given twice")
        check_policy_name(n)
    return items


def make_policy(
    name: str,
    observation_space: gym.Space,
    action_space: gym.Space,
    controller_index: Mapping[float | str, int],
    device: str = "cpu",
) -> FixedPolicy | GuardedFixedPolicy | RandomPolicy | EnvDriverPolicy | ModelPolicy:
    """The policy a command-line name stands for (see the module docstring).

    :param name: ``hctrl:PATH``, ``hctrl+MODE:PATH``, ``cilqr:K``, ``cilqr+MODE:K``, ``random`` or ``sumo`` (not
        ``cilqr:all``: see :func:`make_policies`).
    :param observation_space: the env's observation space (a model is checked against it).
    :param action_space: the env's action space, ``Discrete(n)`` over the controller bank.
    :param controller_index: the bank's reference speeds (m/s, of its planners) and member names -> action index
        (:func:`~hctrl_sumo.agents.env_factory.controller_index`).
    :raises PolicyError: an unknown name, an unknown v_ref or member, a bad model.
    """
    check_policy_name(name)
    if name == ALL_FIXED:
        raise PolicyError(f"policy '{ALL_FIXED}' stands for every controller of the bank; here name one, cilqr:K")
    kind, _, arg = name.partition(":")
    model, _, mode = kind.partition("+")
    if model == "hctrl":
        return ModelPolicy(arg, observation_space, action_space, device=device, action=MODES[mode] if mode else None,
                           bank=getattr(controller_index, "record", None))
    speeds = {k: i for k, i in controller_index.items() if not isinstance(k, str)}
    if model == "cilqr":
        v_ref = float(arg)
        if v_ref not in speeds:
            known = ", ".join(f"{v:g}" for v in sorted(speeds))
            raise PolicyError(f"policy '{name}': no controller with v_ref {v_ref:g} m/s in the bank ({known})")
        if mode:
            return GuardedFixedPolicy(speeds[v_ref], sorted(speeds, key=speeds.get), mode)
        return FixedPolicy(speeds[v_ref])
    if kind == "fixed":
        members = {k: i for k, i in controller_index.items() if isinstance(k, str)}
        if arg in members:
            return FixedPolicy(members[arg])
        n = int(action_space.n) if isinstance(action_space, gym.spaces.Discrete) else 0
        if arg.isdigit() and int(arg) < n:
            return FixedPolicy(int(arg))
        raise PolicyError(f"policy '{name}': no member {arg!r} in the bank (its members: "
                          f"{', '.join(sorted(members, key=members.get))}; or fixed:0 to fixed:{n - 1})")
    if name == "random":
        if not isinstance(action_space, gym.spaces.Discrete):
            raise PolicyError(f"policy 'random': needs a Discrete action space, got {_one_line(action_space)}")
        return RandomPolicy(int(action_space.n))
    return EnvDriverPolicy(SUMO_DRIVER_CONFIG)


def make_policies(
    names: str,
    observation_space: gym.Space,
    action_space: gym.Space,
    controller_index: Mapping[float | str, int],
    device: str = "cpu",
) -> dict[str, FixedPolicy | GuardedFixedPolicy | RandomPolicy | EnvDriverPolicy | ModelPolicy]:
    """Policies for a comma-separated list of names, keyed by the name as written; ``cilqr:all`` becomes
    ``cilqr:K`` for each controller of the bank, or ``fixed:NAME`` for each member of a bank that is not one
    planner per reference speed (a controller also named on its own is evaluated once).

    :raises PolicyError: an empty list, a repeated name, or any bad name (see :func:`make_policy`).
    """
    speeds = [k for k in sorted(controller_index, key=controller_index.get) if not isinstance(k, str)]
    members = [k for k in sorted(controller_index, key=controller_index.get) if isinstance(k, str)]
    # the paper's kind of bank keeps its cilqr:K names (tables and journals read them)
    every = [f"cilqr:{v:g}" for v in speeds] if not members or len(speeds) == len(members) else [
        f"fixed:{m}" for m in members]
    expanded: list[str] = []
    for n in split_policy_names(names):
        expanded += every if n == ALL_FIXED else [n]
    return {n: make_policy(n, observation_space, action_space, controller_index, device=device)
            for n in dict.fromkeys(expanded)}
