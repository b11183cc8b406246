"""Training sweeps: one training run per grid point of run-spec values and per seed, here or on Ray Tune.

A grid is ``--grid KEY=V1,V2`` options over run spec keys (values as in a run spec file: ``1e-4``,
``[64, 64]``, ``true``, ``ddqn``). Each trial is a normal run folder ``out/trials/<point>/seed<S>`` (as
``hctrl train`` writes: checkpoints, TensorBoard, ``evaluations.csv``), so a trial resumes as a training run
does, from its last checkpoint. ``out/sweep_run.json`` records what the sweep was asked for; a sweep started again
on the same folder must ask for the same, and goes on where it stopped: finished trials are kept as they are,
interrupted ones continue from their checkpoints. With the Ray engine, Ray Tune runs the trials
(``out/tune`` is its experiment, restored on a second start), each reporting its training evaluations to Tune.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import json
import sys
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hctrl_sumo.agents.runspec import RunSpec, run_spec_toml
from hctrl_sumo.agents.train import train
from hctrl_sumo.errors import ConfigError, SpecError
from hctrl_sumo.fileio import atomic_write_json, check_folder
from hctrl_sumo.spec import from_dict

MAX_SEED = 2**31 - 1
TRIALS_DIR = "trials"
TUNE_DIR = "tune"
RECORD = "sweep_run.json"
TUNE_METRICS = ("timesteps", "mean_return", "completion_rate", "collision_rate", "mean_length")
"""The columns of a training evaluation that a trial reports to Tune."""


def _split_values(text: str) -> list[str]:
    """``text`` split at the commas outside brackets and quotes (``[64, 64],[128, 128]`` is two values)."""
    items, depth, quote, start = [], 0, "", 0
    for k, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:k])
            start = k + 1
    items.append(text[start:])
    return [s.strip() for s in items]


def _value(text: str) -> Any:
    """A grid value as TOML reads it; a bare word (``ddqn``) is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _spec_data(spec: RunSpec) -> dict[str, Any]:
    return tomllib.loads(run_spec_toml(spec))["run"]


def parse_grid(options: Sequence[str], base: RunSpec) -> list[tuple[str, list[Any]]]:
    """The grid of ``--grid KEY=V1,V2`` options: ``[(key, [value, ...]), ...]`` in the order given.

    Each value is checked as a run spec file's would be, on top of ``base``.

    :raises SpecError: a malformed option, an unknown key, a key or value given twice, a value of the wrong
        type or out of range (one line naming the option).
    """
    grid: list[tuple[str, list[Any]]] = []
    for option in options:
        key, sep, rest = option.partition("=")
        key = key.strip()
        if not sep or not key or not rest.strip():
            raise SpecError(f"--grid {option!r}: expected KEY=V1,V2,...")
        if key in (k for k, _ in grid):
            raise SpecError(f"--grid {key}: given twice")
        values = []
        for text in _split_values(rest):
            if not text:
                raise SpecError(f"--grid {option!r}: an empty value")
            value = from_spec_value(base, key, _value(text))
            if value in values:
                raise SpecError(f"--grid {key}: value {text} given twice")
            values.append(value)
        grid.append((key, values))
    if not grid:
        raise SpecError("hctrl sweep needs at least one --grid KEY=V1,V2")
    return grid


def from_spec_value(base: RunSpec, key: str, value: Any) -> Any:
    """``value`` for run spec key ``key`` as the spec stores it, checked on top of ``base``.

    :raises SpecError: an unknown key, a wrong type, a value out of range.
    """
    spec = from_dict(RunSpec, {**_spec_data(base), key: value}, "--grid", SpecError)
    return getattr(spec, key)


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``A-B`` (inclusive), ``A`` or ``A,B,C``.

    :raises ConfigError: a malformed list, a range that ends before it starts, a seed out of range or repeated.
    """
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ConfigError(f"--seeds {text!r}: expected A-B, A or A,B,C (integers from 0)") from None
        if last < first:
            raise ConfigError(f"--seeds {text}: the range {first}-{last} ends before it starts")
        for seed in range(first, last + 1):
            if not 0 <= seed <= MAX_SEED:
                raise ConfigError(f"--seeds {text}: seed {seed} out of range (0 to {MAX_SEED})")
            if seed in seeds:
                raise ConfigError(f"--seeds {text}: seed {seed} given twice")
            seeds.append(seed)
    return seeds


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "x".join(map(str, value))
    return str(value)


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: a grid point (run spec key -> value) and a seed."""

    point: tuple[tuple[str, Any], ...]
    seed: int

    @property
    def point_name(self) -> str:
        """The grid point as a folder name, e.g. ``learning_rate=0.0001+gamma=0.9``."""
        return "+".join(f"{k}={_text(v)}" for k, v in self.point)

    @property
    def name(self) -> str:
        return f"{self.point_name}/seed{self.seed}"

    def folder(self, out: Path) -> Path:
        """The trial's run folder in sweep folder ``out``."""
        return out / TRIALS_DIR / self.point_name / f"seed{self.seed}"

    def spec(self, base: RunSpec) -> RunSpec:
        return dataclasses.replace(base, **dict(self.point))


def trials_of(grid: Sequence[tuple[str, Sequence[Any]]], seeds: Sequence[int]) -> list[Trial]:
    """Every grid point (the product of the grid's values, first key slowest) with every seed."""
    keys = [k for k, _ in grid]
    return [Trial(tuple(zip(keys, values)), seed)
            for values in itertools.product(*(v for _, v in grid)) for seed in seeds]


@dataclass(frozen=True)
class SweepJob:
    """What every trial of a sweep shares: the env, the base run spec, the length, the sweep folder."""

    env_id: str
    env_config: Mapping[str, Any] | None
    base: RunSpec
    timesteps: int
    n_envs: int
    out: Path

    def run(self, trial: Trial, report: Callable[[Mapping[str, Any]], None] | None = None) -> Path:
        """Train ``trial`` to the sweep's length, resuming its run folder when it has one; its ``model.zip``."""
        folder = self.folder(trial)
        return train(self.env_id, self.env_config, trial.spec(self.base), self.timesteps, self.n_envs, trial.seed,
                     folder, resume=(folder / "run.json").is_file(), progress=False,
                     command=f"hctrl sweep trial {trial.name} (in {self.out})", after_evaluation=report)

    def folder(self, trial: Trial) -> Path:
        return trial.folder(self.out)


def _record(job: SweepJob, grid: Sequence[tuple[str, Sequence[Any]]], seeds: Sequence[int]) -> dict[str, Any]:
    return json.loads(json.dumps({
        "env_id": job.env_id, "env_config": None if job.env_config is None else dict(job.env_config),
        "spec": run_spec_toml(job.base), "grid": [[k, list(v)] for k, v in grid], "seeds": list(seeds),
        "timesteps": job.timesteps, "n_envs": job.n_envs}))


def start_sweep(job: SweepJob, grid: Sequence[tuple[str, Sequence[Any]]], seeds: Sequence[int]) -> list[Trial]:
    """Record the sweep in ``job.out`` (or check that a sweep already there is this one); its trials.

    :raises ConfigError: ``job.out`` holds another sweep (it names the first difference).
    """
    if job.timesteps <= 0 or job.n_envs <= 0:
        raise ConfigError(f"timesteps and n_envs must be positive, got {job.timesteps} and {job.n_envs}")
    out = check_folder(job.out)
    record, path = _record(job, grid, seeds), out / RECORD
    if path.is_file():
        stored = json.loads(path.read_text())
        for key, value in record.items():
            if stored.get(key) != value:
                raise ConfigError(f"{path}: the sweep in {out} has another {key} ({stored.get(key)!r}); "
                                  f"use the same options or another --out")
    elif out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"{out}: not empty and not a sweep folder; choose another --out")
    else:
        atomic_write_json(path, record)
    return trials_of(grid, seeds)


def run_local(job: SweepJob, trials: Sequence[Trial], progress: bool = True) -> None:
    """Train the trials one after another in this process."""
    for k, trial in enumerate(trials):
        if progress:
            sys.stderr.write(f"trial {k + 1}/{len(trials)}: {trial.name}\n")
        job.run(trial)


def _tune_trial(config: Mapping[str, Any], job: SweepJob, keys: tuple[str, ...]) -> None:
    """The Tune trainable: one trial of ``job``, chosen by Tune's config (the grid keys and ``seed``)."""
    from ray import tune

    trial = Trial(tuple((k, _stored(config[k])) for k in keys), int(config["seed"]))

    def report(row: Mapping[str, Any]) -> None:
        tune.report({k: row[k] for k in TUNE_METRICS})

    job.run(trial, report)


def _stored(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def run_tune(job: SweepJob, grid: Sequence[tuple[str, Sequence[Any]]], seeds: Sequence[int],
             cpus_per_trial: float, progress: bool = True) -> None:
    """Run the trials on Ray Tune in the connected Ray cluster; a sweep folder with a Tune experiment in it is
    restored (finished trials kept, unfinished ones started again, resuming their run folders).

    Trials whose worker dies are tried again (twice), from their last checkpoint.

    :param cpus_per_trial: CPUs Tune reserves for each trial.
    :raises ConfigError: a trial failed (its error is in ``out/tune``).
    """
    from ray import tune

    keys = tuple(k for k, _ in grid)
    trainable = tune.with_resources(tune.with_parameters(_tune_trial, job=job, keys=keys), {"cpu": cpus_per_trial})
    path = (job.out / TUNE_DIR).resolve()
    if tune.Tuner.can_restore(str(path)):
        tuner = tune.Tuner.restore(str(path), trainable, resume_unfinished=True, resume_errored=True)
    else:
        space = {k: tune.grid_search(list(values)) for k, values in grid}
        space["seed"] = tune.grid_search(list(seeds))
        # reuse_actors: a trial's process goes on to the next trial, without importing the training stack again
        tuner = tune.Tuner(
            trainable, param_space=space, tune_config=tune.TuneConfig(reuse_actors=True),
            run_config=tune.RunConfig(name=TUNE_DIR, storage_path=str(path.parent), verbose=1 if progress else 0,
                                      failure_config=tune.FailureConfig(max_failures=2)))
    # Tune prints its progress (and, even when silent, its experiment's table) on stdout, which is kept for --json
    with contextlib.redirect_stdout(sys.stderr if progress else io.StringIO()):
        results = tuner.fit()
    if results.errors:
        raise ConfigError(f"{len(results.errors)} trial(s) of the sweep failed (details in {path}): "
                          f"{' '.join(str(results.errors[0]).split())[:300]}")
