"""The benchmark's summary over maps: per map, agent mode and policy, the episodes of all its folds pooled; one score
per policy over the dataset; written as ``benchmark.md``, ``benchmark.csv`` and ``benchmark.json``.

Pooling keeps the pairs: episode ``i`` of fold ``k`` is the same episode for every policy, so the pooled lists stay
aligned and the paired comparison (:func:`~hctrl_sumo.eval.paired.paired_comparison`) runs on them as on one
evaluation. Each map's reference is its best single controller (``cilqr:K``) by pooled mean return.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hctrl_sumo.eval.journal import journal_path
from hctrl_sumo.eval.metrics import Z_95, EpisodeMetrics, aggregate, wilson_interval
from hctrl_sumo.eval.paired import ORACLE_NAME, default_reference, paired_comparison
from hctrl_sumo.fileio import atomic_write_texts, json_text

SUMMARY_FILES = ("benchmark.md", "benchmark.csv", "benchmark.json")
SCORE_METHOD = (
    "Each policy's score in an agent mode is made over the maps that ran: (1) the mean over maps of its "
    "collision-free completion rate (episodes that reached the end of their route without a collision, over the "
    "finished episodes of all the map's folds pooled), and (2) the mean over maps of its paired return difference "
    "to the map's best single controller (the cilqr:K of highest pooled mean return), episode by episode on the "
    "same seeded episodes. Intervals: Wilson 95 % for rates, normal 95 % for the mean return, paired bootstrap "
    "95 % for return differences.")
ROW_KEYS = ("episodes", "failed", "avg_return", "return_ci_low", "return_ci_high", "collision_rate",
            "collision_ci_low", "collision_ci_high", "completion_rate", "completion_ci_low", "completion_ci_high",
            "clean_completion_rate", "clean_completion_ci_low", "clean_completion_ci_high", "mean_time_to_complete")
PAIRED_KEYS = {"return_diff": "mean_diff", "return_diff_ci_low": "ci_low", "return_diff_ci_high": "ci_high",
               "better": "better", "worse": "worse", "tied": "tied"}
"""A summary row's key -> the key of its paired comparison row."""


def read_records(folder: Path, name: str) -> list[EpisodeMetrics]:
    """Policy ``name``'s journaled episodes in an evaluation folder, in episode order."""
    lines = journal_path(folder, name).read_text(encoding="utf-8").splitlines()[1:]
    records = [EpisodeMetrics.from_json(json.loads(line)) for line in lines if line.strip()]
    return sorted(records, key=lambda r: r.episode)


def policy_row(records: Sequence[EpisodeMetrics]) -> dict[str, Any]:
    """A policy's pooled row: :func:`aggregate`'s rates and return, the return's interval, and the collision-free
    completion rate."""
    row = aggregate(records)
    ok = [e for e in records if not e.failed]
    returns = np.asarray([e.episode_return for e in ok], dtype=float)
    half = Z_95 * float(returns.std(ddof=1)) / math.sqrt(len(ok)) if len(ok) > 1 else math.nan
    clean = sum(1 for e in ok if e.completed and not e.crashed)
    low, high = wilson_interval(clean, len(ok))
    row.update(return_ci_low=row["avg_return"] - half, return_ci_high=row["avg_return"] + half,
               clean_completion_rate=clean / len(ok) if ok else math.nan, clean_completion_ci_low=low,
               clean_completion_ci_high=high)
    return {k: row[k] for k in ROW_KEYS}


def mode_summary(out: Path, evaluations: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One map's agent mode: every policy's episodes of all its evaluations pooled, paired against the best single
    controller, with the per-episode best of the bank (``oracle``)."""
    names = list(json.loads((out / evaluations[0]["dir"] / "results.json").read_text(encoding="utf-8"))["policies"])
    pooled = {n: [r for ev in evaluations for r in read_records(out / ev["dir"], n)] for n in names}
    rows = {n: policy_row(pooled[n]) for n in names}
    reference = default_reference({n: aggregate(pooled[n]) for n in names})
    oracle = None
    if reference is not None:
        paired = paired_comparison(pooled, reference)
        for n in names:
            rows[n].update({k: paired["policies"][n][v] for k, v in PAIRED_KEYS.items()})
        oracle = paired["oracle"]
    return {"reference": reference, "policies": rows, "oracle": oracle}


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def summarise(settings: Mapping[str, Any], maps: Mapping[str, dict[str, Any]], without: Sequence[str],
              out: Path) -> dict[str, Any]:
    """The ``benchmark.json`` object: the settings, each map's entry with its pooled summary per agent mode (read
    from the evaluation folders under ``out``), the score per policy and mode (:data:`SCORE_METHOD`), the maps that
    failed and those without recordings."""
    out_maps: dict[str, dict[str, Any]] = {}
    for name, entry in maps.items():
        entry = dict(entry)
        if entry["status"] == "ok":
            entry["summary"] = {mode: mode_summary(out, evs)
                                for mode, evs in entry["evaluations"].items()}
        out_maps[name] = entry
    score: dict[str, dict[str, Any]] = {}
    for mode in settings["agents"]:
        done = [e["summary"][mode] for e in out_maps.values() if e["status"] == "ok"]
        names = list(done[0]["policies"]) if done else []
        score[mode] = {n: {"maps": sum(1 for s in done if n in s["policies"]),
                           "clean_completion_rate": _mean([s["policies"][n]["clean_completion_rate"] for s in done]),
                           "collision_rate": _mean([s["policies"][n]["collision_rate"] for s in done]),
                           "return_diff": _mean([s["policies"][n].get("return_diff", math.nan) for s in done])}
                       for n in names}
    return {"benchmark": dict(settings), "score_method": SCORE_METHOD, "score": score, "maps": out_maps,
            "maps_without_recordings": list(without),
            "failed": [n for n, e in out_maps.items() if e["status"] != "ok"]}


def num(v: Any, digits: int = 2) -> str:
    """A number as the tables show it: ``-`` where undefined."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def with_interval(row: Mapping[str, Any], key: str, low: str, high: str) -> str:
    return f"{num(row.get(key))} [{num(row.get(low))}, {num(row.get(high))}]"


SCORE_COLUMNS = ("Agents", "Policy", "Maps", "Collision-free completion (mean over maps)",
                 "Return − best single controller (mean over maps)", "Collision rate (mean over maps)")
MAP_COLUMNS = ("Map", "Agents", "Policy", "Return [95% CI]", "Collision [95% CI]", "Completion [95% CI]",
               "Collision-free completion [95% CI]", "Return − map's best cilqr:K [95% CI]", "Episodes (failed)")
FIDELITY_COLUMNS = ("Recording", "Vehicles", "Replay position error median / max (m)", "Missing vehicle-frames",
                    "SUMO-driven on time", "Travel-time ratio median [p10, p90]", "Collisions (replay / SUMO)",
                    "Teleports")


def score_rows(summary: Mapping[str, Any]) -> list[list[str]]:
    return [[mode, n, str(s["maps"]), num(s["clean_completion_rate"]), num(s["return_diff"]), num(s["collision_rate"])]
            for mode, rows in summary["score"].items() for n, s in rows.items()]


def map_rows(summary: Mapping[str, Any]) -> list[list[str]]:
    """The per map x policy table; a failed map is one row with its cause."""
    rows = []
    for name, entry in summary["maps"].items():
        if entry["status"] != "ok":
            rows.append([name, "-", "-", f"failed: {entry['error']}", *["-"] * (len(MAP_COLUMNS) - 4)])
            continue
        for mode, s in entry["summary"].items():
            for n, r in s["policies"].items():
                rows.append([name, mode, n, with_interval(r, "avg_return", "return_ci_low", "return_ci_high"),
                             with_interval(r, "collision_rate", "collision_ci_low", "collision_ci_high"),
                             with_interval(r, "completion_rate", "completion_ci_low", "completion_ci_high"),
                             with_interval(r, "clean_completion_rate", "clean_completion_ci_low",
                                           "clean_completion_ci_high"),
                             with_interval(r, "return_diff", "return_diff_ci_low", "return_diff_ci_high"),
                             f"{r['episodes']} ({r['failed']})"])
            if s["oracle"] is not None:
                o = s["oracle"]
                rows.append([name, mode, ORACLE_NAME, "-", "-", "-", "-",
                             f"{num(o['mean_diff'])} [{num(o['ci_low'])}, {num(o['ci_high'])}]", str(o["episodes"])])
    return rows


def fidelity_rows(entry: Mapping[str, Any]) -> list[list[str]]:
    rows = []
    for k, f in entry.get("fidelity", {}).items():
        replay, reactive = f["replay"], f["reactive"]
        err, q = replay["position_error_m"], reactive.get("travel_time_ratio", {})
        share = reactive.get("arrived_on_time_share")
        rows.append([k, str(replay["vehicles"]), f"{num(err.get('median'), 3)} / {num(err.get('max'), 3)}",
                     str(replay["missing_vehicle_frames"]), "-" if share is None else f"{100 * share:.1f} %",
                     f"{num(q.get('median'))} [{num(q.get('p10'))}, {num(q.get('p90'))}]",
                     f"{replay['collisions']} / {reactive['collisions']}", str(reactive.get("teleports", "-"))])
    return rows


def conversion_line(entry: Mapping[str, Any]) -> str:
    c = entry.get("conversion")
    if not c:
        return "not converted"
    return (f"{c['lanelets_mapped']}/{c['lanelets']} lanelets carried by SUMO lanes, {c['successors_connected']}/"
            f"{c['routing_successors']} successors connected, centrelines within {c['max_centerline_deviation_m']} m "
            f"of their lanes, {len(c['structure_warnings'])} structure warnings")


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    return lines + ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]


def settings_line(summary: Mapping[str, Any]) -> str:
    b = summary["benchmark"]
    return (f"Dataset `{b['dataset_dir']}`, maps `{b['maps']}`, policies `{b['policies']}`, {b['episodes']} episodes "
            f"per fold and agent mode ({', '.join(b['agents'])}), seed {b['seed']}")


def summary_markdown(summary: Mapping[str, Any]) -> str:
    lines = ["# Benchmark", "", settings_line(summary) + ".", "", "## Score over the dataset", "",
             summary["score_method"], ""]
    lines += markdown_table(SCORE_COLUMNS, score_rows(summary))
    lines += ["", "## Per map and policy", ""] + markdown_table(MAP_COLUMNS, map_rows(summary))
    if summary["maps_without_recordings"]:
        lines += ["", "Maps without recordings (not benchmarked): " + ", ".join(summary["maps_without_recordings"])]
    for name, entry in summary["maps"].items():
        lines += ["", f"## {name}", "", f"Conversion: {conversion_line(entry)}."]
        if entry["status"] != "ok":
            lines += ["", f"Failed: {entry['error']}"]
        if entry.get("fidelity"):
            lines += ["", "Fidelity, each recording run whole in SUMO:", ""]
            lines += markdown_table(FIDELITY_COLUMNS, fidelity_rows(entry))
        for mode, evs in entry.get("evaluations", {}).items():
            refs = ", ".join(f"[{ev['split']} (test {ev['test']})]({ev['dir']}/results.md)" for ev in evs)
            lines += ["", f"Evaluations, {mode}: {refs}"]
    return "\n".join(lines) + "\n"


CSV_COLUMNS = ("map", "status", "error", "agents", "policy", "reference", *ROW_KEYS, *PAIRED_KEYS)


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def summary_csv(summary: Mapping[str, Any]) -> str:
    """One row per map x agent mode x policy (full precision); a failed map is one row with its error."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for name, entry in summary["maps"].items():
        if entry["status"] != "ok":
            writer.writerow([name, entry["status"], entry["error"], *[""] * (len(CSV_COLUMNS) - 3)])
            continue
        for mode, s in entry["summary"].items():
            for n, r in s["policies"].items():
                writer.writerow([name, "ok", "", mode, n, s["reference"] or "",
                                 *(_cell(r.get(k, "")) for k in (*ROW_KEYS, *PAIRED_KEYS))])
    return buf.getvalue()


def write_summary(summary: Mapping[str, Any], out: str | Path) -> list[Path]:
    """``benchmark.md``, ``benchmark.csv`` and ``benchmark.json`` in ``out``, each written atomically, as one set."""
    texts = (summary_markdown(summary), summary_csv(summary), json_text(summary, indent=2) + "\n")
    return atomic_write_texts({Path(out) / name: text for name, text in zip(SUMMARY_FILES, texts)})
