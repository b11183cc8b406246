"""The training run spec: algorithm and hyperparameters, a TOML ``[run]`` table loaded into a frozen dataclass.

The documented defaults live in :class:`RunSpec` and, for reading, in ``default_run.toml`` beside this module
(a test keeps the two equal). A ``--spec FILE`` may set any subset of the keys; the rest keep their defaults.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hctrl_sumo.errors import SpecError
from hctrl_sumo.spec import from_dict, load_spec

DEFAULT_RUN_SPEC = Path(__file__).with_name("default_run.toml")


@dataclass(frozen=True)
class RunSpec:
    """Hyperparameters of one training run (times are in coordinator steps, i.e. environment steps)."""

    algo: str = field(default="ddqn", metadata={"choices": ("ddqn", "dqn"), "doc": "Double DQN, or vanilla DQN"})
    hidden_layers: tuple[int, ...] = field(
        default=(256, 256),
        metadata={"positive": True, "non_empty": True, "doc": "units of the MLP's fully connected hidden layers"},
    )
    dueling: bool = field(default=False, metadata={
        "doc": "dueling Q-network: the last hidden layer feeds a state value and advantages (Q = V + A - mean A)"})
    learning_rate: float = field(default=5e-4, metadata={"positive": True, "doc": "Adam step size"})
    buffer_size: int = field(default=50_000, metadata={"positive": True, "doc": "replay buffer capacity (transitions)"})
    learning_starts: int = field(default=1_000, metadata={"non_negative": True, "doc": "steps before the first update"})
    batch_size: int = field(default=64, metadata={"positive": True, "doc": "minibatch size"})
    gamma: float = field(default=0.95, metadata={"min": 0.0, "max": 1.0, "doc": "discount per coordinator step"})
    train_freq: int = field(default=1, metadata={"positive": True, "doc": "environment steps between updates"})
    gradient_steps: int = field(default=1, metadata={"positive": True, "doc": "gradient steps per update"})
    n_steps: int = field(default=1, metadata={"positive": True, "doc": "n of the n-step return"})
    target_update_interval: int = field(
        default=500, metadata={"positive": True, "doc": "environment steps between target-network copies"}
    )
    exploration_fraction: float = field(
        default=0.3, metadata={"min": 0.0, "max": 1.0, "doc": "fraction of training over which epsilon decays"}
    )
    exploration_initial_eps: float = field(default=1.0, metadata={"min": 0.0, "max": 1.0, "doc": "initial epsilon"})
    exploration_final_eps: float = field(default=0.05, metadata={"min": 0.0, "max": 1.0, "doc": "final epsilon"})
    exploration_hold: int = field(default=1, metadata={
        "positive": True, "doc": "an exploring step holds its random controller for up to this many steps "
                                 "(zeta(2) lengths, ez-greedy); 1: SB3's epsilon-greedy"})
    action_mask: str = field(default="none", metadata={
        "choices": ("none", "failure", "plan"),
        "doc": "train masked (ddqn only): the env's [action] mask, and exploration, greedy choice and Double-DQN "
               "target among the controllers it leaves"})
    max_grad_norm: float = field(default=10.0, metadata={"positive": True, "doc": "gradient-norm clipping"})
    checkpoint_every: int = field(
        default=5_000, metadata={"positive": True, "doc": "environment steps between checkpoints (model + buffer)"}
    )
    eval_every: int = field(
        default=5_000, metadata={"non_negative": True, "doc": "environment steps between evaluations (0: none)"}
    )
    eval_episodes: int = field(default=10, metadata={"positive": True, "doc": "episodes per evaluation"})
    eval_seed: int = field(
        default=1_000_000, metadata={"non_negative": True, "doc": "evaluation episode i is reset with eval_seed + i"}
    )

    def __post_init__(self) -> None:
        if self.exploration_final_eps > self.exploration_initial_eps:
            raise ValueError("exploration_final_eps must not exceed exploration_initial_eps")
        if self.action_mask != "none" and (self.algo != "ddqn" or self.exploration_hold > 1):
            raise ValueError("action_mask needs algo = \"ddqn\" and exploration_hold = 1")


def load_run_spec(path: str | Path | None = None) -> RunSpec:
    """Load a run spec from the ``[run]`` table of ``path`` (the documented defaults when ``None``).

    :raises SpecError: a missing or malformed file, an unknown key, a value out of range (one line).
    """
    return load_spec(RunSpec, DEFAULT_RUN_SPEC if path is None else path, table="run", error=SpecError)


def _override_value(text: str) -> Any:
    """A TOML value (``1e-3``, ``[64, 64]``, ``true``, ``"dqn"``); anything else is the string itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):
        return text


def with_overrides(spec: RunSpec, items: Sequence[str]) -> RunSpec:
    """``spec`` with one-off ``KEY=VALUE`` overrides (``hctrl train --set``), checked as a spec file is.

    A value is read as TOML (``learning_rate=1e-3``, ``hidden_layers=[64,64]``, ``dueling=true``), else taken as
    a string (``algo=dqn``).

    :raises SpecError: an item without ``=``, an unknown key, a value of the wrong type or out of range; the
        message begins with ``--set`` and names the key.
    """
    data: dict[str, Any] = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
    data = {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise SpecError(f"--set {item!r}: expected KEY=VALUE")
        key = key.strip()
        if key not in data:
            raise SpecError(f"--set: run: unknown key {key!r} (expected one of: {', '.join(data)})")
        data[key] = _override_value(text.strip())
    return from_dict(RunSpec, data, "--set: run", SpecError)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


def run_spec_toml(spec: RunSpec) -> str:
    """``spec`` as a TOML ``[run]`` table that :func:`load_run_spec` reads back to an equal spec."""
    lines = ["[run]"]
    lines += [f"{f.name} = {_toml_value(getattr(spec, f.name))}" for f in dataclasses.fields(spec)]
    return "\n".join(lines) + "\n"
