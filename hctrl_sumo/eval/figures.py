"""Figures of episodes and training runs, in the manner of the H-CtRL paper's Fig. 4 and Fig. 5.

- :func:`plot_episode`: the map's lanelet boundaries, the recorded vehicles' paths, the ego's driven path with a
  marker at every coordinator step coloured by the chosen controller's reference speed (dark red for low, green
  for high), and three snapshots (entering, the slowest moment, exiting) with the vehicles as oriented boxes.
- :func:`plot_speed`: speed against arc length along the route and task progress against time, one curve per
  policy on the same seeded episode, with a cross where an episode ended early (collision, controller failure,
  leaving the road).
- :func:`plot_training`: mean return, completion and collision rate of the evaluation during training against
  training steps, from a run folder's ``evaluations.csv``.

The figures only read :class:`~hctrl_sumo.eval.rollout.EpisodeRecord` records (the episodes are run by
:mod:`hctrl_sumo.eval.rollout`), as the video in :mod:`hctrl_sumo.eval.video` does. Figures are written
atomically; bad input raises an :class:`~hctrl_sumo.errors.HctrlError` before anything is written.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import BoundaryNorm, Colormap, LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.fileio import atomic_open, check_file, check_input
from hctrl_sumo.eval.map_lines import MapLines, box_corners, draw_map, map_lines
from hctrl_sumo.eval.rollout import EpisodeRecord, rollout_policies

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
EGO_COLOUR = "#2ca02c"
OTHER_COLOUR = "#1f77b4"
SNAPSHOT_HALF_WIDTH = 28.0  # m, half the side of a snapshot's square window around the ego
OVERVIEW_MARGIN = 15.0  # m, around the route and the ego's path in the overview
# Dark red (slow) through orange and yellow-green to green (fast); the hue rises monotonically along it.
VREF_CMAP: Colormap = LinearSegmentedColormap.from_list(
    "vref", [(0.42, 0.0, 0.0), (0.80, 0.08, 0.04), (0.95, 0.55, 0.05), (0.72, 0.76, 0.10), (0.10, 0.62, 0.16)])
TRAINING_COLUMNS = ("timesteps", "mean_return", "completion_rate", "collision_rate")
OPTIONAL_TRAINING_COLUMNS = ("std_return", "episodes")


def display_name(name: str) -> str:
    """A policy name as figures show it: ``hctrl:PATH`` keeps only the model's folder and file name."""
    kind, _, arg = name.partition(":")
    if kind == "hctrl" and arg:
        parts = Path(arg).parts[-2:]
        return f"hctrl:{'/'.join(parts)}"
    return name


def check_figure_path(out: str | Path, suffixes: Sequence[str] = FIGURE_SUFFIXES) -> Path:
    """``out`` as a path, checked to end with one of ``suffixes`` and to be writable
    (:func:`~hctrl_sumo.fileio.check_file`).

    :raises ConfigError: another suffix, or ``out`` is a folder.
    :raises OutputError: no file can be written there (the path and the system's reason).
    """
    path = Path(out)
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{path}: output must end with {', '.join(suffixes)}")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a file")
    return check_file(path)


def _save(fig: Figure, out: Path, dpi: int = 110) -> Path:
    # Figures are made without pyplot, so no GUI backend is ever involved and nothing needs closing.
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format=out.suffix.lower().lstrip("."), dpi=dpi)
    return out


def _draw_box(ax: Axes, x: float, y: float, h: float, length: float, width: float, colour: str,
              gid: str, zorder: int = 4) -> None:
    ax.add_patch(Polygon(box_corners(x, y, h, length, width), closed=True, facecolor=colour, edgecolor="black",
                         lw=0.6, alpha=0.9, zorder=zorder, gid=gid))
    # A short tick from the centre to the front shows which way the vehicle faces.
    ax.plot([x, x + 0.5 * length * math.cos(h)], [y, y + 0.5 * length * math.sin(h)], color="black", lw=0.6,
            zorder=zorder + 1)


# -- episode figure ------------------------------------------------------------------------------------------


def vref_norm(v_refs: Sequence[float]) -> BoundaryNorm:
    """A norm giving each of the bank's reference speeds its own colour of :data:`VREF_CMAP`."""
    v = np.unique(np.asarray(v_refs, dtype=float))
    if len(v) == 1:
        edges = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        mids = 0.5 * (v[1:] + v[:-1])
        edges = np.concatenate([[v[0] - (mids[0] - v[0])], mids, [v[-1] + (v[-1] - mids[-1])]])
    return BoundaryNorm(edges, VREF_CMAP.N)


def snapshot_steps(trace: EpisodeRecord) -> list[tuple[str, int]]:
    """Three coordinator-step states to show: entering (the start), the slowest in between, and the last one
    (``exiting`` when the task was completed, else ``end``)."""
    last = len(trace.t) - 1
    if last >= 2:
        slowest = 1 + int(np.argmin(trace.ego[1:last, 2]))
    else:
        slowest = min(1, last)
    return [("entering", 0), ("slowest" if last >= 2 else "middle", slowest),
            ("exiting" if trace.end_reason is None else "end", last)]


def _other_paths(trace: EpisodeRecord) -> dict[str, np.ndarray]:
    paths: dict[str, list[np.ndarray]] = {}
    for ids, state in zip(trace.other_ids, trace.others):
        for vid, row in zip(ids, state):
            paths.setdefault(vid, []).append(row[:2])
    return {vid: np.array(p) for vid, p in paths.items()}


def _overview_limits(trace: EpisodeRecord, lines: MapLines) -> tuple[float, float, float, float]:
    """A square window around the route and the ego's path, kept inside the map where the map allows."""
    xy = np.vstack([trace.route.centerline, np.column_stack([trace.substeps["x"], trace.substeps["y"]])])
    lo, hi = xy.min(axis=0) - OVERVIEW_MARGIN, xy.max(axis=0) + OVERVIEW_MARGIN
    half = 0.5 * float((hi - lo).max())
    centre = 0.5 * (lo + hi)
    mx0, mx1, my0, my1 = lines.bounds()
    cx = min(max(centre[0], mx0 + half), mx1 - half) if mx1 - mx0 > 2 * half else 0.5 * (mx0 + mx1)
    cy = min(max(centre[1], my0 + half), my1 - half) if my1 - my0 > 2 * half else 0.5 * (my0 + my1)
    return cx - half, cx + half, cy - half, cy + half


def _draw_overview(ax: Axes, trace: EpisodeRecord, lines: MapLines) -> Any:
    draw_map(ax, lines)
    route = trace.route.centerline
    ax.plot(route[:, 0], route[:, 1], color="0.55", lw=0.8, ls=(0, (1, 2)), zorder=2, gid="route",
            label="task route")
    for k, (vid, path) in enumerate(_other_paths(trace).items()):
        ax.plot(path[:, 0], path[:, 1], color=OTHER_COLOUR, lw=0.8, alpha=0.45, zorder=2, gid="other_path",
                label="recorded vehicles" if k == 0 else None)
    ax.plot(trace.substeps["x"], trace.substeps["y"], color="black", lw=1.4, zorder=3, gid="ego_path",
            label="ego path")
    x, y, _, h = trace.ego[0]
    _draw_box(ax, x, y, h, *trace.ego_size, colour=EGO_COLOUR, gid="ego_start")
    v = trace.chosen_v_refs()
    chosen = ~np.isnan(v)
    # A marker where each coordinator step began, coloured by the controller chosen there.
    points = trace.ego[:-1]
    scatter = ax.scatter(points[chosen, 0], points[chosen, 1], c=v[chosen], cmap=VREF_CMAP,
                         norm=vref_norm(trace.v_refs), s=46, edgecolors="black", linewidths=0.6, zorder=5,
                         gid="controller_markers")
    if (~chosen).any():
        ax.scatter(points[~chosen, 0], points[~chosen, 1], color="0.6", s=30, edgecolors="black", linewidths=0.5,
                   zorder=5, gid="env_markers", label="SUMO driver")
    end = trace.ego[-1]
    if trace.ended_early:
        ax.plot(end[0], end[1], marker="X", color="black", ms=12, zorder=6, ls="none", label=trace.outcome)
    x0, x1, y0, y1 = _overview_limits(trace, lines)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    return scatter


def _draw_snapshot(ax: Axes, trace: EpisodeRecord, lines: MapLines, label: str, k: int) -> None:
    draw_map(ax, lines)
    x, y, v, h = trace.ego[k]
    sub_t = trace.substeps["t"]
    past = sub_t <= trace.t[k] + 1e-9
    ax.plot(trace.substeps["x"][past], trace.substeps["y"][past], color="black", lw=1.0, zorder=3)
    for row in trace.others[k]:
        _draw_box(ax, *row[[0, 1, 3, 4, 5]], colour=OTHER_COLOUR, gid="other_box")
    _draw_box(ax, x, y, h, *trace.ego_size, colour=EGO_COLOUR, gid="ego_box", zorder=6)
    ax.set_xlim(x - SNAPSHOT_HALF_WIDTH, x + SNAPSHOT_HALF_WIDTH)
    ax.set_ylim(y - SNAPSHOT_HALF_WIDTH, y + SNAPSHOT_HALF_WIDTH)
    controller = ""
    if k < trace.steps:
        c = int(trace.controllers[k])
        controller = f", next {trace.controller_names[c]}" if c >= 0 else ", SUMO driver"
    ax.set_title(f"{label}: t = {trace.t[k]:.0f} s, v = {v:.1f} m/s{controller}", fontsize=9)
    ax.tick_params(labelsize=7)


def episode_figure(trace: EpisodeRecord, map_path: str | Path, title: str | None = None) -> Figure:
    """The figure of one episode: an overview (map, recorded vehicles, the ego's path with a marker per
    coordinator step coloured by the chosen controller's v_ref) above three snapshots (entering, slowest, exiting).

    :param trace: the episode.
    :param map_path: the scenario's Lanelet2 map.
    :param title: figure title (default: policy, seed, task, outcome).
    """
    lines = map_lines(map_path)
    fig = Figure(figsize=(15.5, 10.5))
    grid = fig.add_gridspec(3, 2, width_ratios=[2.45, 1.0], hspace=0.28, wspace=0.08,
                            left=0.05, right=0.98, bottom=0.05, top=0.93)
    ax = fig.add_subplot(grid[:, 0], gid="overview")
    scatter = _draw_overview(ax, trace, lines)
    if (trace.controllers >= 0).any():  # no colour scale where SUMO's driver drove the whole episode
        bar = fig.colorbar(scatter, ax=ax, fraction=0.035, pad=0.015, ticks=sorted(set(trace.v_refs)))
        bar.set_label("chosen controller's reference speed v_ref [m/s]")
        bar.ax.set_gid("colourbar")
    for col, (label, k) in enumerate(snapshot_steps(trace)):
        _draw_snapshot(fig.add_subplot(grid[col, 1], gid=f"snapshot_{label}"), trace, lines, label, k)
    fig.suptitle(title or f"{display_name(trace.policy)}, seed {trace.seed}: {trace.task} turn, "
                 f"{trace.outcome} after {trace.t[-1]:.1f} s (return {trace.total_reward:.2f})", fontsize=13)
    return fig


def plot_episode(scenario: str, policy: str, seed: int, out: str | Path, dataset_dir: str | Path | None = None,
                 agents: str | None = None, duration: float | None = None, progress: bool = False,
                 env_config: Mapping[str, Any] | None = None) -> Path:
    """Run ``policy`` on the seeded episode and write its :func:`episode_figure` to ``out``.

    :param out: ``.png``, ``.pdf`` or ``.svg``.
    :param progress: show the episode's progress on stderr.
    :param env_config: env config keys over the scenario's (``controllers``: another bank).
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    path = check_figure_path(out)
    (trace,) = rollout_policies(scenario, [policy], seed, dataset_dir, agents, duration, progress=progress,
                                env_config=env_config)
    return _save(episode_figure(trace, load_scenario(scenario, dataset_dir).map_path), path)


# -- speed figure --------------------------------------------------------------------------------------------


def speed_figure(traces: Sequence[EpisodeRecord], title: str | None = None) -> Figure:
    """Speed against arc length along the route (left) and task progress against time (right), one curve per
    policy, with a cross where an episode ended early (the paper's Fig. 5).

    :param traces: episodes of several policies on the same seeded episode.
    """
    fig = Figure(figsize=(13, 4.8))
    ax_s, ax_p = fig.subplots(1, 2)
    colours = matplotlib.colormaps["tab10"]
    for k, tr in enumerate(traces):
        colour = colours(k % 10)
        s = tr.arc_length()
        label = f"{display_name(tr.policy)} ({tr.outcome})"
        ax_s.plot(s, tr.substeps["v"], color=colour, lw=1.6, label=label, gid="speed")
        ax_p.plot(tr.t, tr.progress, color=colour, lw=1.6, marker="o", ms=3, label=label, gid="progress")
        if tr.ended_early:
            ax_s.plot(s[-1], tr.substeps["v"][-1], marker="x", color=colour, ms=13, mew=3, ls="none", gid="end_cross")
            ax_p.plot(tr.t[-1], tr.progress[-1], marker="x", color=colour, ms=13, mew=3, ls="none", gid="end_cross")
    ax_s.set_xlabel("position along the route s [m]")
    ax_s.set_ylabel("speed [m/s]")
    ax_s.set_ylim(bottom=0.0)
    ax_p.set_xlabel("time [s]")
    ax_p.set_ylabel("task progress")
    ax_p.set_ylim(-0.02, 1.05)
    for ax in (ax_s, ax_p):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    first = traces[0]
    crosses = " (x: ended early)" if any(tr.ended_early for tr in traces) else ""
    fig.suptitle(title or f"seed {first.seed}: {first.task} turn, route {first.route.length:.0f} m{crosses}",
                 fontsize=11)
    fig.tight_layout()
    return fig


def plot_speed(scenario: str, policies: str | Sequence[str], seed: int, out: str | Path,
               dataset_dir: str | Path | None = None, agents: str | None = None,
               duration: float | None = None, progress: bool = False,
               env_config: Mapping[str, Any] | None = None) -> Path:
    """Run every policy on the seeded episode and write their :func:`speed_figure` to ``out``.

    :param progress: show the episodes' progress on stderr.
    :param env_config: env config keys over the scenario's (``controllers``: another bank).
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    path = check_figure_path(out)
    traces = rollout_policies(scenario, policies, seed, dataset_dir, agents, duration, progress=progress,
                              env_config=env_config)
    return _save(speed_figure(traces), path)


# -- training figure -----------------------------------------------------------------------------------------


def read_evaluations(run_dir: str | Path) -> dict[str, np.ndarray]:
    """The columns of a training run's ``evaluations.csv`` as float arrays, sorted by ``timesteps``.

    :raises ConfigError: no such folder or file, a missing column, a value that is not a number, no rows.
    """
    root = Path(run_dir)
    if not root.is_dir():
        raise ConfigError(f"{root}: training run folder not found")
    path = root / "evaluations.csv"
    if not path.exists():  # a folder there is said as such by check_input
        raise ConfigError(f"{path}: not found (the run has not evaluated yet, or is not a training run folder)")
    check_input(path, ConfigError)
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in TRAINING_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ConfigError(f"{path}: missing column '{missing[0]}'")
        rows = []
        for line, row in enumerate(reader, start=2):
            try:
                rows.append({k: float(v) for k, v in row.items()
                             if k in (*TRAINING_COLUMNS, *OPTIONAL_TRAINING_COLUMNS) and v not in (None, "")})
            except (TypeError, ValueError):
                raise ConfigError(f"{path}:{line}: not a number in {dict(row)}") from None
    if not rows:
        raise ConfigError(f"{path}: no evaluation rows")
    rows.sort(key=lambda r: r["timesteps"])
    keys = [k for k in rows[0] if all(k in r for r in rows)]
    return {k: np.array([r[k] for r in rows]) for k in keys}


def training_figure(data: Mapping[str, np.ndarray], title: str | None = None) -> Figure:
    """Mean evaluation return (with one standard deviation), completion rate and collision rate against
    training steps.

    :param data: columns as :func:`read_evaluations` returns them.
    """
    fig = Figure(figsize=(14, 4.2))
    axes = fig.subplots(1, 3)
    steps = data["timesteps"]
    ax = axes[0]
    ax.plot(steps, data["mean_return"], color="black", marker="o", ms=3, gid="mean_return")
    if "std_return" in data:
        ax.fill_between(steps, data["mean_return"] - data["std_return"], data["mean_return"] + data["std_return"],
                        color="0.5", alpha=0.25, lw=0, label="± one standard deviation")
        ax.legend(fontsize=8, loc="lower right")
    ax.set_ylabel("mean return")
    for ax, key, colour, label in ((axes[1], "completion_rate", EGO_COLOUR, "completion rate [%]"),
                                   (axes[2], "collision_rate", "#d62728", "collision rate [%]")):
        ax.plot(steps, 100.0 * data[key], color=colour, marker="o", ms=3, gid=key)
        ax.set_ylim(-3, 103)
        ax.set_ylabel(label)
    for ax in axes:
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    episodes = data.get("episodes")
    each = f" ({', '.join(f'{n:g}' for n in np.unique(episodes))} greedy episodes each)" if episodes is not None else ""
    fig.suptitle(title or f"evaluation during training{each}", fontsize=11)
    fig.tight_layout()
    return fig


def plot_training(run_dir: str | Path, out: str | Path) -> Path:
    """Write the :func:`training_figure` of a training run folder to ``out``.

    :raises ConfigError: a bad output suffix, or see :func:`read_evaluations`.
    """
    path = check_figure_path(out)
    data = read_evaluations(run_dir)
    return _save(training_figure(data), path)


# -- the demo's figures --------------------------------------------------------------------------------------


def demo_figures(out_dir: str | Path, scenario: str, policies: str | Sequence[str], seed: int,
                 dataset_dir: str | Path | None = None, training_dir: str | Path | None = None,
                 agents: str | None = None, duration: float | None = None,
                 progress: bool = False, env_config: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """One figure of each kind: ``episode.png`` (the first policy), ``speed.png`` (all policies on the seeded
    episode) and, with ``training_dir``, ``training.png``.

    :param out_dir: the folder to write them in.
    :param training_dir: a training run folder (with ``evaluations.csv``), or ``None`` for no training figure.
    :param progress: show the episodes' progress on stderr.
    :param env_config: env config keys over the scenario's (``controllers``: another bank).
    :return: kind (``episode``, ``speed``, ``training``) -> path written.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    out = Path(out_dir)
    data = read_evaluations(training_dir) if training_dir is not None else None
    traces = rollout_policies(scenario, policies, seed, dataset_dir, agents, duration, progress=progress,
                              env_config=env_config)
    written = {
        "episode": _save(episode_figure(traces[0], load_scenario(scenario, dataset_dir).map_path),
                         out / "episode.png"),
        "speed": _save(speed_figure(traces), out / "speed.png"),
    }
    if data is not None:
        written["training"] = _save(training_figure(data), out / "training.png")
    return written
