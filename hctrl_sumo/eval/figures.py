"""Figures of episodes and training runs, in the manner of the H-CtRL paper's Fig. 4 and Fig. 5.

- :func:`plot_episode`: the map's lanelet boundaries, the recorded vehicles' paths, the ego's driven path with a
  marker at every coordinator step coloured by the chosen controller's reference speed (dark red for low, green
  for high), and three snapshots (entering, the slowest moment, exiting) with the vehicles as oriented boxes.
- :func:`plot_speed`: speed against arc length along the route and task progress against time, one curve per
  policy on the same seeded episode, with a cross where an episode ended early (collision, controller failure,
  leaving the road).
- :func:`plot_training`: mean return, completion and collision rate of the evaluation during training against
  training steps, from a run folder's ``evaluations.csv``.

Episodes are run once with :func:`trace_episodes` into :class:`EpisodeTrace` records, which the figures (and the
video in :mod:`hctrl_sumo.eval.video`) draw from. Figures are written atomically; bad input raises an
:class:`~hctrl_sumo.errors.HctrlError` before anything is written.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import BoundaryNorm, Colormap, LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from rich.console import Console
from rich.progress import Progress, TextColumn

from hctrl_sumo.agents.env_factory import controller_v_refs, env_config_for, env_id_for, make_env
from hctrl_sumo.agents.policies import make_policy, split_policy_names
from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.fileio import atomic_open
from hctrl_sumo.maps.lanelet_map import load_map
from hctrl_sumo.maps.routes import TaskRoute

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


@dataclass
class EpisodeTrace:
    """What one episode did, at every coordinator step and every 0.1 s sub-step.

    Coordinator-step arrays have ``K + 1`` rows: the state after reset, then after each of the ``K`` steps.

    :param policy: the policy's name as written on the command line.
    :param seed: the episode's reset seed.
    :param route: the ego's task route.
    :param task: ``left``, ``right``, ``straight`` or ``uturn``.
    :param ego_size: ego length and width (m).
    :param v_refs: reference speed (m/s) of each controller of the bank.
    :param controller_names: bank names (``cilqr:3``), by action index.
    :param t: (K + 1,) time of each coordinator step's state (s from the episode's start).
    :param ego: (K + 1, 4) ego x, y [m], speed [m/s], heading [rad].
    :param progress: (K + 1,) task progress, 0..1.
    :param others: K + 1 arrays (M_k, 6) of the other vehicles: x, y, speed, heading, length, width.
    :param other_ids: K + 1 lists of their ids.
    :param controllers: (K,) the action index chosen at each step (-1 where the environment drove the ego).
    :param substeps: ``t, x, y, v, psi, accel, steer, ttc`` over every 0.1 s sub-step, the reset state first.
    :param end_reason: why it ended: ``None`` (completed), ``time limit``, ``collision``, ...
    :param total_reward: the episode's return.
    :param frames: ``rgb_array`` frames (K + 1) when rendered, else empty.
    """

    policy: str
    seed: int
    route: TaskRoute
    task: str
    ego_size: tuple[float, float]
    v_refs: tuple[float, ...]
    controller_names: tuple[str, ...]
    t: np.ndarray
    ego: np.ndarray
    progress: np.ndarray
    others: list[np.ndarray]
    other_ids: list[list[str]]
    controllers: np.ndarray
    substeps: dict[str, np.ndarray]
    end_reason: str | None
    total_reward: float
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def steps(self) -> int:
        """Number of coordinator steps."""
        return len(self.controllers)

    @property
    def ended_early(self) -> bool:
        """Ended by a collision, a controller failure or leaving the road (not completed, not the time limit)."""
        return self.end_reason not in (None, "time limit")

    @property
    def outcome(self) -> str:
        """``completed``, ``time limit`` or the reason it ended early."""
        return "completed" if self.end_reason is None else self.end_reason

    def chosen_v_refs(self) -> np.ndarray:
        """(K,) reference speed (m/s) of the controller chosen at each step; NaN where the environment drove."""
        v = np.asarray(self.v_refs, dtype=float)
        return np.where(self.controllers >= 0, v[np.clip(self.controllers, 0, len(v) - 1)], np.nan)

    def arc_length(self) -> np.ndarray:
        """Arc length (m) along the route of every sub-step position, projected forward step by step."""
        s_out = np.empty(len(self.substeps["x"]))
        hint = None
        for i, (x, y) in enumerate(zip(self.substeps["x"], self.substeps["y"])):
            s_out[i], _ = self.route.project(np.array([x, y]), s_hint=hint)
            hint = s_out[i]
        return s_out


def display_name(name: str) -> str:
    """A policy name as figures show it: ``hctrl:PATH`` keeps only the model's folder and file name."""
    kind, _, arg = name.partition(":")
    if kind == "hctrl" and arg:
        parts = Path(arg).parts[-2:]
        return f"hctrl:{'/'.join(parts)}"
    return name


def check_figure_path(out: str | Path, suffixes: Sequence[str] = FIGURE_SUFFIXES) -> Path:
    """``out`` as a path, checked to end with one of ``suffixes``.

    :raises ConfigError: another suffix, or ``out`` is a folder.
    """
    path = Path(out)
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{path}: output must end with {', '.join(suffixes)}")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a file")
    return path


def _save(fig: Figure, out: Path, dpi: int = 110) -> Path:
    # Figures are made without pyplot, so no GUI backend is ever involved and nothing needs closing.
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format=out.suffix.lower().lstrip("."), dpi=dpi)
    return out


# -- running episodes ----------------------------------------------------------------------------------------


def _substep_row(env: Any) -> dict[str, np.ndarray]:
    u = env.unwrapped
    x, y, v, h = (float(a) for a in u.episode.ego)
    return {"t": np.array([0.0]), "x": np.array([x]), "y": np.array([y]), "v": np.array([v]),
            "psi": np.array([h]), "accel": np.array([0.0]), "steer": np.array([0.0]), "ttc": np.array([math.inf])}


def trace_episode(env: Any, policy: Any, name: str, seed: int, render: bool = False,
                  on_step: Callable[[int], None] | None = None) -> EpisodeTrace:
    """Run one episode of ``policy`` on ``env`` reset with ``seed`` and record it.

    :param env: a coordinator environment (``render_mode="rgb_array"`` when ``render``).
    :param policy: a policy of :mod:`hctrl_sumo.agents.policies`.
    :param name: the policy's name (kept in the trace).
    :param seed: the reset seed.
    :param render: keep an ``rgb_array`` frame of the start and of every coordinator step.
    :param on_step: called with the step count after each coordinator step (progress display).
    """
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    u = env.unwrapped
    bank = u.bank
    drives_itself = u.config["ego_driver"] != "cilqr"
    t, ego, progress = [0.0], [u.episode.ego.copy()], [0.0]
    others, ids = [u.episode.others.copy()], [list(u.episode.others_ids)]
    controllers: list[int] = []
    subs = [_substep_row(env)]
    frames = [env.render()] if render else []
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs, info))
        done = bool(terminated or truncated)
        total += float(reward)
        controllers.append(-1 if drives_itself else int(info["controller"]))
        step_t = np.asarray(info["substeps"]["t"], dtype=float)
        # An episode can end part-way through a step (a collision), or before its first sub-step (a failure).
        t.append(float(step_t[-1]) if len(step_t) else t[-1])
        ego.append(np.asarray(info["ego"], dtype=float).copy())
        progress.append(float(info["progress"]))
        others.append(u.episode.others.copy())
        ids.append(list(u.episode.others_ids))
        subs.append({k: np.asarray(v, dtype=float) for k, v in info["substeps"].items()})
        if render:
            frames.append(env.render())
        if on_step is not None:
            on_step(len(controllers))
    substeps = {k: np.concatenate([s[k] for s in subs]) for k in subs[0]}
    return EpisodeTrace(
        policy=name, seed=seed, route=u.episode.route, task=str(info["task"]), ego_size=tuple(u.episode.ego_size),
        v_refs=tuple(float(v) for v in bank.spec.v_refs), controller_names=tuple(bank.names),
        t=np.asarray(t), ego=np.asarray(ego), progress=np.asarray(progress), others=others, other_ids=ids,
        controllers=np.asarray(controllers, dtype=int), substeps=substeps, end_reason=info["end"],
        total_reward=total, frames=frames,
    )


def episode_config(scenario: str, dataset_dir: str | Path | None = None, agents: str | None = None,
                   duration: float | None = None, split: str = "test") -> tuple[str, dict[str, Any]]:
    """The env id and config of a scenario's episodes for figures (the test split, as evaluation uses).

    :param duration: episode time limit (s); the env's default when ``None``.
    :raises ScenarioError: an unknown scenario.
    """
    env_id = env_id_for(scenario, dataset_dir)
    load_scenario(scenario, dataset_dir)  # an unknown scenario of a dataset folder fails here, before any env
    config = {**env_config_for(scenario, dataset_dir, agents), "split": split}
    if duration is not None:
        config["duration"] = float(duration)
    return env_id, config


def trace_episodes(scenario: str, policies: str | Sequence[str], seed: int, dataset_dir: str | Path | None = None,
                   agents: str | None = None, duration: float | None = None, render: bool = False,
                   progress: bool = False) -> list[EpisodeTrace]:
    """Run every policy on the same episode (``reset(seed=seed)`` of the scenario's test split) and trace it.

    Policies that need the same env config share one environment; each environment is closed before the next
    is made.

    :param scenario: a bundled scenario, or one of ``dataset_dir``.
    :param policies: comma-separated names or a list: ``hctrl:MODEL.zip``, ``cilqr:K``, ``random``, ``sumo``.
    :param seed: the episode's reset seed.
    :param dataset_dir: an INTERACTION dataset folder, or ``None`` for the bundled scenarios.
    :param agents: ``replay`` or ``reactive`` traffic (the env's default when ``None``).
    :param duration: episode time limit (s), the env's default when ``None``.
    :param render: keep ``rgb_array`` frames.
    :param progress: show the policy and its step count on stderr while the episodes run.
    :raises PolicyError, ScenarioError, ConfigError: bad input (names are checked before any env starts).
    """
    names = split_policy_names(policies if isinstance(policies, str) else ",".join(policies))
    env_id, config = episode_config(scenario, dataset_dir, agents, duration)
    render_mode = "rgb_array" if render else None
    traces: list[EpisodeTrace] = []
    bar = Progress(TextColumn("{task.description}"), TextColumn("step {task.completed:.0f}"),
                   console=Console(stderr=True), disable=not progress, transient=True)
    env = make_env(env_id, config, render_mode=render_mode)
    overrides: dict[str, Any] = {}
    try:
        # Every policy is built (and a model checked against the env's spaces) before the first episode runs.
        made = {name: _policy(name, env) for name in names}
        with bar:
            for name, policy in made.items():
                if dict(policy.env_config) != overrides:
                    env.close()
                    overrides = dict(policy.env_config)
                    env = make_env(env_id, {**config, **overrides}, render_mode=render_mode)
                task = bar.add_task(f"{name}, seed {seed}", total=None)
                traces.append(trace_episode(env, policy, name, seed, render=render,
                                            on_step=lambda k, task=task: bar.update(task, completed=k)))
                bar.remove_task(task)
    finally:
        env.close()
    return traces


def _policy(name: str, env: Any) -> Any:
    index = {v: i for i, v in enumerate(controller_v_refs(env))}
    return make_policy(name, env.observation_space, env.action_space, index)


# -- map drawing ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapLines:
    """A map's lanelet shapes, ready to draw: lanelet areas and boundary lines by style.

    :param areas: lanelet polygons (left bound then reversed right bound), (P, 2) each.
    :param lines: ``(xy, style)`` per boundary line string, style one of ``curb``, ``solid``, ``dashed``,
        ``virtual``, ``stop``.
    """

    areas: list[np.ndarray]
    lines: list[tuple[np.ndarray, str]]

    def bounds(self) -> tuple[float, float, float, float]:
        """x min, x max, y min, y max of every line (m)."""
        xy = np.concatenate([a for a, _ in self.lines] + self.areas)
        return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def _line_style(attributes: Any) -> str:
    kind = attributes["type"] if "type" in attributes else ""
    subtype = attributes["subtype"] if "subtype" in attributes else ""
    if kind in ("curbstone", "road_border", "guard_rail", "fence", "wall"):
        return "curb"
    if kind == "virtual":
        return "virtual"
    if kind == "stop_line":
        return "stop"
    if kind in ("line_thin", "line_thick"):
        return "dashed" if "dashed" in subtype else "solid"
    return "other"


def map_lines(map_path: str | Path) -> MapLines:
    """The lanelet areas and boundary line strings of a Lanelet2 map, in the dataset's projected metres.

    :raises MapError: an unreadable map.
    """
    lmap = load_map(map_path).lanelet_map
    areas = []
    for ll in lmap.laneletLayer:
        left = np.array([(p.x, p.y) for p in ll.leftBound])
        right = np.array([(p.x, p.y) for p in ll.rightBound])
        areas.append(np.vstack([left, right[::-1]]))
    lines = []
    for ls in lmap.lineStringLayer:
        style = _line_style(ls.attributes)
        if style == "other" or len(ls) < 2:
            continue
        lines.append((np.array([(p.x, p.y) for p in ls]), style))
    return MapLines(areas, lines)


_LINE_KW = {
    "curb": {"color": "0.15", "lw": 1.4, "ls": "-"},
    "solid": {"color": "0.45", "lw": 0.9, "ls": "-"},
    "dashed": {"color": "0.45", "lw": 0.9, "ls": (0, (5, 4))},
    "virtual": {"color": "0.72", "lw": 0.6, "ls": (0, (2, 3))},
    "stop": {"color": "0.3", "lw": 1.4, "ls": "-"},
}


def draw_map(ax: Axes, lines: MapLines) -> None:
    """Lanelet areas (light grey) and boundaries (kerbs black, markings grey, virtual lines dotted)."""
    for area in lines.areas:
        ax.add_patch(Polygon(area, closed=True, facecolor="0.93", edgecolor="none", zorder=0))
    for xy, style in lines.lines:
        ax.plot(xy[:, 0], xy[:, 1], zorder=1, gid="map", **_LINE_KW[style])
    ax.set_aspect("equal")
    ax.set_facecolor("white")


def box_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of an oriented box centred at ``x, y`` (m), heading in radians."""
    c, s = math.cos(heading), math.sin(heading)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [0.5 * length, 0.5 * width]
    return np.column_stack([x + half[:, 0] * c - half[:, 1] * s, y + half[:, 0] * s + half[:, 1] * c])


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


def snapshot_steps(trace: EpisodeTrace) -> list[tuple[str, int]]:
    """Three coordinator-step states to show: entering (the start), the slowest in between, and the last one
    (``exiting`` when the task was completed, else ``end``)."""
    last = len(trace.t) - 1
    if last >= 2:
        slowest = 1 + int(np.argmin(trace.ego[1:last, 2]))
    else:
        slowest = min(1, last)
    return [("entering", 0), ("slowest" if last >= 2 else "middle", slowest),
            ("exiting" if trace.end_reason is None else "end", last)]


def _other_paths(trace: EpisodeTrace) -> dict[str, np.ndarray]:
    paths: dict[str, list[np.ndarray]] = {}
    for ids, state in zip(trace.other_ids, trace.others):
        for vid, row in zip(ids, state):
            paths.setdefault(vid, []).append(row[:2])
    return {vid: np.array(p) for vid, p in paths.items()}


def _overview_limits(trace: EpisodeTrace, lines: MapLines) -> tuple[float, float, float, float]:
    """A square window around the route and the ego's path, kept inside the map where the map allows."""
    xy = np.vstack([trace.route.centerline, np.column_stack([trace.substeps["x"], trace.substeps["y"]])])
    lo, hi = xy.min(axis=0) - OVERVIEW_MARGIN, xy.max(axis=0) + OVERVIEW_MARGIN
    half = 0.5 * float((hi - lo).max())
    centre = 0.5 * (lo + hi)
    mx0, mx1, my0, my1 = lines.bounds()
    cx = min(max(centre[0], mx0 + half), mx1 - half) if mx1 - mx0 > 2 * half else 0.5 * (mx0 + mx1)
    cy = min(max(centre[1], my0 + half), my1 - half) if my1 - my0 > 2 * half else 0.5 * (my0 + my1)
    return cx - half, cx + half, cy - half, cy + half


def _draw_overview(ax: Axes, trace: EpisodeTrace, lines: MapLines) -> Any:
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


def _draw_snapshot(ax: Axes, trace: EpisodeTrace, lines: MapLines, label: str, k: int) -> None:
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


def episode_figure(trace: EpisodeTrace, map_path: str | Path, title: str | None = None) -> Figure:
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
                 agents: str | None = None, duration: float | None = None, progress: bool = False) -> Path:
    """Run ``policy`` on the seeded episode and write its :func:`episode_figure` to ``out``.

    :param out: ``.png``, ``.pdf`` or ``.svg``.
    :param progress: show the episode's progress on stderr.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    path = check_figure_path(out)
    (trace,) = trace_episodes(scenario, [policy], seed, dataset_dir, agents, duration, progress=progress)
    return _save(episode_figure(trace, load_scenario(scenario, dataset_dir).map_path), path)


# -- speed figure --------------------------------------------------------------------------------------------


def speed_figure(traces: Sequence[EpisodeTrace], title: str | None = None) -> Figure:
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
               duration: float | None = None, progress: bool = False) -> Path:
    """Run every policy on the seeded episode and write their :func:`speed_figure` to ``out``.

    :param progress: show the episodes' progress on stderr.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    path = check_figure_path(out)
    traces = trace_episodes(scenario, policies, seed, dataset_dir, agents, duration, progress=progress)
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
    if not path.is_file():
        raise ConfigError(f"{path}: not found (the run has not evaluated yet, or is not a training run folder)")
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
                 progress: bool = False) -> dict[str, Path]:
    """One figure of each kind: ``episode.png`` (the first policy), ``speed.png`` (all policies on the seeded
    episode) and, with ``training_dir``, ``training.png``.

    :param out_dir: the folder to write them in.
    :param training_dir: a training run folder (with ``evaluations.csv``), or ``None`` for no training figure.
    :param progress: show the episodes' progress on stderr.
    :return: kind (``episode``, ``speed``, ``training``) -> path written.
    :raises PolicyError, ScenarioError, ConfigError: bad input, before anything is written.
    """
    out = Path(out_dir)
    data = read_evaluations(training_dir) if training_dir is not None else None
    traces = trace_episodes(scenario, policies, seed, dataset_dir, agents, duration, progress=progress)
    written = {
        "episode": _save(episode_figure(traces[0], load_scenario(scenario, dataset_dir).map_path),
                         out / "episode.png"),
        "speed": _save(speed_figure(traces), out / "speed.png"),
    }
    if data is not None:
        written["training"] = _save(training_figure(data), out / "training.png")
    return written
