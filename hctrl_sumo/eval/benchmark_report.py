"""The benchmark's report: ``index.html``, static and self-contained (its figures are PNG files beside it, its one
script inline), opened from the file system.

It shows the settings, the score over the dataset, the per map x policy table (sortable by any column: a click on a
header sorts by it, a second click the other way), and per map: the map's figure (lanelet areas and boundaries with
the converted SUMO lanes drawn over them), the fidelity figure (each recording's travel-time ratio, SUMO-driven
over recorded), the tables, and an episode figure per policy, every policy on the same seeded episode
(:func:`~hctrl_sumo.eval.figures.episode_figure`).

Figures are made once: a resumed benchmark keeps those it finds.
"""

from __future__ import annotations

import hashlib
import html
import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import sumolib
from matplotlib.figure import Figure

from hctrl_sumo.agents.env_factory import (
    controller_index,
    env_config_for,
    env_id_for,
    make_env,
)
from hctrl_sumo.agents.policies import make_policy
from hctrl_sumo.dataset.scenario import Scenario
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.eval.benchmark_summary import (
    FIDELITY_COLUMNS,
    MAP_COLUMNS,
    SCORE_COLUMNS,
    conversion_line,
    fidelity_rows,
    map_rows,
    score_rows,
    settings_line,
)
from hctrl_sumo.eval.figures import _save, display_name, episode_figure
from hctrl_sumo.eval.map_lines import draw_map, map_lines
from hctrl_sumo.eval.rollout import env_key, rollout
from hctrl_sumo.fileio import atomic_write_text

REPORT_FILE = "index.html"
EPISODE_DPI = 70
"""The episode figures' resolution: a page of a dozen of them stays light."""



def _code_spans(text: str) -> str:
    """``text`` escaped for HTML, its Markdown `code spans` as <code>."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))

def slug(name: str) -> str:
    """A file-safe form of a policy name, with a short hash of it (two names never share a file)."""
    text = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")[:40]
    return f"{text}-{hashlib.sha1(name.encode()).hexdigest()[:6]}"


def network_figure(map_path: Path, net_path: Path) -> Figure:
    """The map's lanelets (areas, boundaries) with the converted network's lanes over them: edge lanes blue,
    junction-internal lanes orange."""
    fig = Figure(figsize=(8.5, 8.5))
    ax = fig.add_subplot()
    draw_map(ax, map_lines(map_path))
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    for edge in net.getEdges(withInternal=True):
        internal = edge.getFunction() == "internal"
        for lane in edge.getLanes():
            xy = np.asarray(lane.getShape(), dtype=float)
            ax.plot(xy[:, 0], xy[:, 1], color="#ff7f0e" if internal else "#1f77b4", lw=0.8, alpha=0.85, zorder=3,
                    gid="sumo_internal_lane" if internal else "sumo_lane")
    ax.plot([], [], color="#1f77b4", label="SUMO edge lanes")
    ax.plot([], [], color="#ff7f0e", label="SUMO junction lanes")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{map_path.stem}: lanelet boundaries (black, grey) and the SUMO lanes", fontsize=10)
    fig.tight_layout()
    return fig


def fidelity_figure(name: str, fidelity: Mapping[str, Mapping[str, Any]]) -> Figure:
    """Each recording's travel-time ratio (SUMO-driven over recorded): median with p10-p90, of all vehicles and of
    those that never queued in the recording; 1 is the recorded time."""
    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot()
    numbers = list(fidelity)
    x = np.arange(len(numbers), dtype=float)
    for offset, key, colour, label in ((-0.12, "travel_time_ratio", "#1f77b4", "all vehicles"),
                                       (0.12, "free_travel_time_ratio", "#2ca02c", "never queued")):
        q = [fidelity[k]["reactive"].get(key, {}) for k in numbers]
        med = np.array([np.nan if r.get("median") is None else r["median"] for r in q], dtype=float)
        low = np.array([np.nan if r.get("p10") is None else r["p10"] for r in q], dtype=float)
        high = np.array([np.nan if r.get("p90") is None else r["p90"] for r in q], dtype=float)
        ax.errorbar(x + offset, med, yerr=[med - low, high - med], fmt="o", color=colour, capsize=4, label=label,
                    gid=key)
    ax.axhline(1.0, color="0.4", lw=0.8, ls="--", label="recorded travel time")
    ax.set_xticks(x, [f"recording {k}" for k in numbers])
    ax.set_xlim(-0.6, len(numbers) - 0.4)
    ax.set_ylabel("travel time, SUMO-driven / recorded")
    ax.set_title(f"{name}: median and p10-p90 over the arrived vehicles", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def episode_figures(scenario: Scenario, root: Path, names: Sequence[str], mode: str, fold: int | None,
                    seed: int, env_config: Mapping[str, Any], folder: Path, out: Path) -> dict[str, str]:
    """Each policy of ``names`` on the episode ``reset(seed=seed)`` of the evaluation's test split, in this
    process, its :func:`episode_figure` in ``folder``; policies that need the same env share one. A figure already
    there is kept.

    :return: policy name -> the figure's path relative to ``out``.
    """
    paths = {n: folder / f"episode-{mode}-{slug(n)}.png" for n in names}
    todo = [n for n in names if not paths[n].is_file()]
    config = {**env_config_for(scenario.name, root, mode, env_config or None, fold), "split": "test"}
    env_id = env_id_for(scenario.name, root)
    env, key = None, None
    try:
        for n in todo:
            if env is None:
                env = make_env(env_id, config)
            policy = make_policy(n, env.observation_space, env.action_space, controller_index(env))
            if env_key(policy) != key:
                env.close()
                env, key = make_env(env_id, {**config, **policy.env_config}), env_key(policy)
            try:
                trace = rollout(env, policy, seed, n)
            except SimulationError:  # the evaluation's journal has this episode's failure; the figure is left out
                env.close()
                env, key = None, None
                continue
            what = "leave-one-out test recording" if fold is not None else "time split"
            title = (f"{display_name(n)} on {scenario.name} ({mode}, {what}), seed {seed}: {trace.task} turn, "
                     f"{trace.outcome} after {trace.t[-1]:.1f} s (return {trace.total_reward:.2f})")
            _save(episode_figure(trace, scenario.map_path, title=title), paths[n], dpi=EPISODE_DPI)
    finally:
        if env is not None:
            env.close()
    return {n: paths[n].relative_to(out).as_posix() for n in names if paths[n].is_file()}


def map_figures(scenario: Scenario, root: Path, out: Path, folder: Path, first: Mapping[str, Any],
                settings: Mapping[str, Any], fidelity: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The map's figures in ``folder``: ``map.png``, ``fidelity.png`` and the episode figures of every policy of
    its first evaluation (``first``), each made only where missing.

    :return: ``{"map", "fidelity", "episodes": {policy: path}}``, paths relative to ``out``.
    """
    stem = scenario.map_path.stem.lstrip(".") or "map"
    made = {"map": folder / "map.png", "fidelity": folder / "fidelity.png"}
    if not made["map"].is_file():
        _save(network_figure(scenario.map_path, folder.parent / "network" / f"{stem}.net.xml"), made["map"], dpi=90)
    if not made["fidelity"].is_file():
        _save(fidelity_figure(scenario.name, fidelity), made["fidelity"], dpi=90)
    names = list(json.loads((out / first["dir"] / "results.json").read_text(encoding="utf-8"))["policies"])
    episodes = episode_figures(scenario, root, names, first["agents"], first["fold"], settings["seed"],
                               settings["env_config"], folder, out)
    return {**{k: p.relative_to(out).as_posix() for k, p in made.items()}, "episodes": episodes}


def _table(columns: Sequence[str], rows: Sequence[Sequence[str]], sortable: bool = False, ident: str = "") -> str:
    th = '<th class="sort">' if sortable else "<th>"
    head = "".join(f"{th}{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    attrs = f' id="{ident}"' if ident else ""
    return f"<table{attrs}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


STYLE = """body{font-family:system-ui,sans-serif;margin:1.5em;max-width:1500px;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:13px}td,th{border:1px solid #ccc;padding:3px 7px}
td{text-align:right}td:first-child,td:nth-child(2),td:nth-child(3){text-align:left}th{background:#f0f0f0}
th.sort{cursor:pointer}th.sort:after{content:" \\2195";color:#999}th.asc:after{content:" \\25B2"}
th.desc:after{content:" \\25BC"}.figs{display:flex;flex-wrap:wrap;gap:10px}.figs img{max-width:100%;border:1px solid #ddd}
.episodes img{width:480px}.failed{color:#b00}"""

SCRIPT = """document.querySelectorAll("table").forEach(function (table) {
  table.querySelectorAll("th.sort").forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = !th.classList.contains("asc");
      table.querySelectorAll("th.sort").forEach(function (h) { h.classList.remove("asc", "desc"); });
      th.classList.add(asc ? "asc" : "desc");
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var text = row.cells[col].textContent.trim(), x = parseFloat(text);
        return isNaN(x) ? [1, text] : [0, x];
      }
      rows.sort(function (a, b) {
        var p = key(a), q = key(b), d = p[0] - q[0] || (p[1] < q[1] ? -1 : p[1] > q[1] ? 1 : 0);
        return asc ? d : -d;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});"""


def _map_section(name: str, entry: Mapping[str, Any]) -> str:
    parts = [f'<h2 id="{html.escape(name)}">{html.escape(name)}</h2>',
             f"<p>Conversion: {html.escape(conversion_line(entry))}.</p>"]
    if entry["status"] != "ok":
        parts.append(f'<p class="failed">Failed: {html.escape(entry["error"])}</p>')
    figures = entry.get("figures", {})
    if figures:
        parts.append('<div class="figs">' + "".join(
            f'<img src="{html.escape(figures[k])}" alt="{k} figure of {html.escape(name)}">'
            for k in ("map", "fidelity")) + "</div>")
    if entry.get("fidelity"):
        parts += ["<h3>Fidelity, each recording run whole in SUMO</h3>",
                  _table(FIDELITY_COLUMNS, fidelity_rows(entry))]
    for mode, evs in entry.get("evaluations", {}).items():
        links = ", ".join(f'<a href="{html.escape(ev["dir"])}/results.md">{html.escape(ev["split"])} (test '
                          f'{html.escape(ev["test"])})</a>' for ev in evs)
        parts.append(f"<p>Evaluations, {html.escape(mode)}: {links}</p>")
    episodes = figures.get("episodes", {})
    if episodes:
        parts += ["<h3>Every policy on the same seeded episode</h3>", '<div class="figs episodes">' + "".join(
            f'<a href="{html.escape(p)}"><img src="{html.escape(p)}" alt="episode of {html.escape(n)}"></a>'
            for n, p in episodes.items()) + "</div>"]
    return "\n".join(parts)


def report_html(summary: Mapping[str, Any]) -> str:
    """The page: settings, the score, the sortable per map x policy table, and a section per map."""
    maps = summary["maps"]
    toc = " · ".join(f'<a href="#{html.escape(n)}">{html.escape(n)}</a>'
                     + (' <span class="failed">(failed)</span>' if e["status"] != "ok" else "") for n, e in maps.items())
    without = summary["maps_without_recordings"]
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', "<title>hctrl benchmark</title>",
             f"<style>{STYLE}</style></head><body>", "<h1>Benchmark</h1>",
             f"<p>{_code_spans(settings_line(summary))}.</p>", f"<p>Maps: {toc}</p>"]
    if without:
        parts.append(f"<p>Maps without recordings (not benchmarked): {html.escape(', '.join(without))}</p>")
    parts += ["<h2>Score over the dataset</h2>", f"<p>{html.escape(summary['score_method'])}</p>",
              _table(SCORE_COLUMNS, score_rows(summary), sortable=True, ident="score"),
              "<h2>Per map and policy</h2><p>Click a column's header to sort by it.</p>",
              _table(MAP_COLUMNS, map_rows(summary), sortable=True, ident="summary")]
    parts += [_map_section(n, e) for n, e in maps.items()]
    parts += [f"<script>{SCRIPT}</script>", "</body></html>"]
    return "\n".join(parts) + "\n"


def write_report(summary: Mapping[str, Any], out: str | Path) -> Path:
    """``index.html`` in ``out``, written atomically."""
    path = Path(out) / REPORT_FILE
    atomic_write_text(path, report_html(summary))
    return path
