"""A training sweep end to end: the trials (:mod:`hctrl_sumo.agents.sweep`), then every trial's model on the
training split, a table per trial and per grid point, and the chosen trial in ``out/best/``.

The choice is made on the training recordings only (the test split stays for reporting it): the grid point with
the highest mean return over its seeds, and within it the seed with the highest return. The train-split
evaluation is an ordinary journaled evaluation in ``out/selection/`` (it resumes like ``hctrl evaluate``).

``out/sweep.{md,csv,json}``: one row per trial (its grid values, seed, train-split return, completion and
collision rates, and its last training evaluation) and one summary per grid point (mean and standard deviation
over seeds); in the CSV, each trial's row carries its grid point's summary columns.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import math
import shutil
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hctrl_sumo.agents.env_factory import SubprocessEnv, make_env
from hctrl_sumo.agents.policies import ModelPolicy
from hctrl_sumo.agents.runspec import RunSpec
from hctrl_sumo.agents.sweep import SweepJob, Trial, parse_grid, parse_seeds, run_local, run_tune, start_sweep
from hctrl_sumo.cluster import check_engine, ray_session
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.eval.evaluate import available_cpus, evaluate
from hctrl_sumo.fileio import atomic_write_json, atomic_write_texts, check_folder, json_text, staging_dir
from hctrl_sumo.planning.threads import cpu_share

SELECTION_DIR = "selection"
BEST_DIR = "best"
BEST_FILES = ("model.zip", "run.toml", "run.json", "command.txt", "evaluations.csv")
METRICS = ("avg_return", "completion_rate", "collision_rate")


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _last_evaluation(folder: Path) -> dict[str, Any]:
    path = folder / "evaluations.csv"
    if not path.is_file():
        return {}
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    last = rows[-1]
    return {"train_eval_timesteps": int(last["timesteps"]), "train_eval_mean_return": float(last["mean_return"])}


def _spread(values: Sequence[float]) -> tuple[float, float]:
    ok = [v for v in values if not math.isnan(v)]
    if not ok:
        return math.nan, math.nan
    return statistics.fmean(ok), statistics.pstdev(ok)


def summarise(job: SweepJob, trials: Sequence[Trial], results: Mapping[str, Mapping[str, Any]],
              keys: Sequence[str]) -> dict[str, Any]:
    """The sweep's JSON object: ``trials`` (a row each), ``points`` (mean and std over seeds) and ``best``."""
    rows = []
    for trial in trials:
        r = results[trial.name]
        rows.append({**{k: v for k, v in trial.point}, "seed": trial.seed, "trial": trial.name,
                     "folder": str(job.folder(trial)), "episodes": r["episodes"], "failed": r["failed"],
                     **{m: r[m] for m in METRICS}, **_last_evaluation(job.folder(trial))})
    points: list[dict[str, Any]] = []
    for trial in trials:
        if trial.point_name in (p["point"] for p in points):
            continue
        mine = [row for t, row in zip(trials, rows) if t.point == trial.point]
        summary: dict[str, Any] = {**dict(trial.point), "point": trial.point_name, "seeds": len(mine)}
        for m in METRICS:
            summary[f"{m}_mean"], summary[f"{m}_std"] = _spread([row[m] for row in mine])
        points.append(summary)

    def score(v: float) -> float:
        return -math.inf if math.isnan(v) else v

    best_point = max(points, key=lambda p: score(p["avg_return_mean"]))
    best = max((row for row in rows if row["trial"].startswith(best_point["point"] + "/")),
               key=lambda row: score(row["avg_return"]))
    return {"keys": list(keys), "trials": rows, "points": points, "best": best["trial"]}


def _with_points(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The trial rows, each with its grid point's summary columns (``<metric>_point_mean``, ``..._std``)."""
    points = {p["point"]: p for p in summary["points"]}
    rows = []
    for row in summary["trials"]:
        p = points[row["trial"].rsplit("/", 1)[0]]
        rows.append({**row, **{f"{m}_point_{s}": p[f"{m}_{s}"] for m in METRICS for s in ("mean", "std")}})
    return rows


def _csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    return buf.getvalue()


def _num(v: Any) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def _markdown(summary: Mapping[str, Any], title: str) -> str:
    keys = summary["keys"]
    lines = [f"## {title}", "", "| " + " | ".join([*keys, "Seed", "Return", "Completion", "Collision",
                                                   "Episodes (failed)", "Chosen"]) + " |",
             "|" + "|".join(["---"] * (len(keys) + 1) + ["---:"] * 4 + ["---"]) + "|"]
    for row in summary["trials"]:
        lines.append("| " + " | ".join([*(str(row[k]) for k in keys), str(row["seed"]),
                                        *(_num(row[m]) for m in METRICS), f"{row['episodes']} ({row['failed']})",
                                        "yes" if row["trial"] == summary["best"] else ""]) + " |")
    lines += ["", "Per grid point, mean ± standard deviation over seeds:", "",
              "| " + " | ".join([*keys, "Seeds", "Return", "Completion", "Collision"]) + " |",
              "|" + "|".join(["---"] * len(keys) + ["---:"] * 4) + "|"]
    for p in summary["points"]:
        lines.append("| " + " | ".join([*(str(p[k]) for k in keys), str(p["seeds"]),
                                        *(f"{_num(p[f'{m}_mean'])} ± {_num(p[f'{m}_std'])}" for m in METRICS)])
                     + " |")
    return "\n".join(lines) + "\n"


def _write_best(job: SweepJob, trial: Trial) -> None:
    """Copy the chosen trial's model and run files to ``out/best`` (replacing a former choice whole)."""
    with staging_dir(job.out / BEST_DIR) as stage:
        for name in BEST_FILES:
            if (job.folder(trial) / name).is_file():
                shutil.copy2(job.folder(trial) / name, stage / name)
        atomic_write_json(stage / "best.json", {"trial": trial.name, "point": dict(trial.point),
                                                "seed": trial.seed, "folder": str(job.folder(trial))})
    for stale in set(p.name for p in (job.out / BEST_DIR).iterdir()) - {*BEST_FILES, "best.json"}:
        (job.out / BEST_DIR / stale).unlink()


def run_sweep(
    env_id: str,
    env_config: Mapping[str, Any] | None,
    base: RunSpec,
    grid_options: Sequence[str],
    seeds: str,
    timesteps: int,
    out_dir: str | Path,
    engine: str = "local",
    address: str | None = None,
    cpus_per_trial: float | None = None,
    n_envs: int = 1,
    episodes: int = 20,
    seed: int = 0,
    progress: bool = True,
    title: str | None = None,
) -> dict[str, Any]:
    """Train every grid point with every seed, evaluate each model on the training split, choose, write tables.

    :param env_id: the env every trial trains on (``gymnasium.make`` id).
    :param env_config: its config; the selection runs it with ``split = "train"``.
    :param base: the run spec the grid's values are set on.
    :param grid_options: ``KEY=V1,V2`` strings (run spec keys).
    :param seeds: ``A-B``, ``A`` or ``A,B,C``.
    :param timesteps: training steps of each trial.
    :param out_dir: the sweep folder (layout in the module docstrings).
    :param engine: ``local`` (trials one after another here) or ``ray`` (Ray Tune).
    :param address: the Ray cluster to join (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``); ``None``: a local one.
    :param cpus_per_trial: CPUs Tune reserves per trial (default ``n_envs``).
    :param n_envs: parallel envs of each trial.
    :param episodes: train-split episodes per trial for the choice.
    :param seed: seed of the first of those episodes.
    :raises SpecError, ConfigError, EngineError: bad input, before anything is written.
    :return: the sweep's JSON object (as in ``sweep.json``).
    """
    grid = parse_grid(grid_options, base)
    seed_list = parse_seeds(seeds)
    check_engine(engine, address)
    if cpus_per_trial is not None and engine != "ray":
        raise ConfigError("--cpus-per-trial is for --engine ray")
    if cpus_per_trial is not None and not cpus_per_trial > 0:
        raise ConfigError(f"--cpus-per-trial: expected a positive number, got {cpus_per_trial}")
    job = SweepJob(env_id, env_config, base, timesteps, n_envs, check_folder(out_dir).resolve())
    trials = start_sweep(job, grid, seed_list)
    with ray_session(address) if engine == "ray" else contextlib.nullcontext():
        if engine == "ray":
            run_tune(job, grid, seed_list, cpus_per_trial or n_envs, progress)
        else:
            run_local(job, trials, progress)
        summary = _select(job, trials, [k for k, _ in grid], episodes, seed, engine, progress, title)
    clean = _nan_to_none(summary)
    atomic_write_texts({job.out / "sweep.json": json_text(clean, indent=2) + "\n",
                        job.out / "sweep.csv": _csv(_with_points(summary)),
                        job.out / "sweep.md": _markdown(summary, title or f"Sweep on {job.env_id}")})
    return clean


def _select(job: SweepJob, trials: Sequence[Trial], keys: Sequence[str], episodes: int, seed: int, engine: str,
            progress: bool, title: str | None) -> dict[str, Any]:
    """Every trial's model on the train split (journaled in ``out/selection``); the summary, with ``best/``."""
    env_id = job.env_id
    train_config = {**(job.env_config or {}), "split": "train"}
    probe = SubprocessEnv(functools.partial(make_env, env_id, train_config))
    try:
        spaces = probe.observation_space, probe.action_space
    finally:
        probe.close()
    policies = {t.name: ModelPolicy(job.folder(t) / "model.zip", *spaces) for t in trials}

    workers = available_cpus()
    threads = cpu_share(workers) if engine != "ray" and workers > 1 else None  # each worker's share of CPUs

    def remote_env(overrides: Mapping[str, Any]) -> SubprocessEnv:
        return SubprocessEnv(functools.partial(make_env, env_id, {**train_config, **overrides}), plan_threads=threads)

    meta = {"env_id": env_id, "split": "train"}
    results = evaluate(remote_env, policies, episodes, seed, job.out / SELECTION_DIR, progress=progress, meta=meta,
                       title=f"{title or env_id}: sweep trials, {episodes} train-split episodes, seed {seed}",
                       jobs=None if engine == "ray" else workers, engine=engine)
    summary = {**summarise(job, trials, results, keys), "episodes": episodes, "seed": seed, **meta}
    _write_best(job, next(t for t in trials if t.name == summary["best"]))
    return summary


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    return _finite(obj)
