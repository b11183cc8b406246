"""The results table (the paper's Table I and more): Markdown, CSV and JSON files, and a console table.

``results`` maps a policy's name (as written on the command line) to its :func:`~hctrl_sumo.eval.metrics.aggregate`
row. JSON: ``{"policies": {NAME: {"avg_return", "collision_rate", "completion_rate", ...}}, ...meta}``, with
undefined values (nan, and inf for a time-to-collision never reached) as ``null``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from hctrl_sumo.eval.metrics import AGGREGATE_KEYS
from hctrl_sumo.fileio import atomic_write_text

RESULT_FILES = ("results.md", "results.csv", "results.json")


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    return v


def results_json(results: Mapping[str, Mapping[str, Any]], meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON object of the results: ``{"policies": {...}, **meta}`` with non-finite numbers as null."""
    return {"policies": {name: _json_value(dict(row)) for name, row in results.items()}, **(meta or {})}


def _num(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.{digits}f}"


def _rate(row: Mapping[str, Any], key: str) -> str:
    return f"{_num(row[f'{key}_rate'])} [{_num(row[f'{key}_ci_low'])}, {_num(row[f'{key}_ci_high'])}]"


COLUMNS = (
    "Policy", "Avg return", "Collision rate [95% CI]", "Completion rate [95% CI]", "Time to complete (s)",
    "Min TTC median / min (s)", "Peak decel mean / max (m/s²)", "RMS jerk (m/s³)", "Episodes (failed)",
)


def _cells(name: str, row: Mapping[str, Any]) -> list[str]:
    return [
        name,
        _num(row["avg_return"]),
        _rate(row, "collision"),
        _rate(row, "completion"),
        _num(row["mean_time_to_complete"], 1),
        f"{_num(row['min_ttc_median'])} / {_num(row['min_ttc_min'])}",
        f"{_num(row['peak_decel_mean'])} / {_num(row['peak_decel_max'])}",
        _num(row["rms_jerk_mean"]),
        f"{row['episodes']} ({row['failed']})",
    ]


def results_markdown(results: Mapping[str, Mapping[str, Any]], title: str | None = None) -> str:
    """A Markdown table, one row per policy."""
    lines = [f"## {title}", ""] if title else []
    lines.append("| " + " | ".join(COLUMNS) + " |")
    lines.append("|" + "|".join("---" if i == 0 else "---:" for i in range(len(COLUMNS))) + "|")
    for name, row in results.items():
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in _cells(name, row)) + " |")
    return "\n".join(lines) + "\n"


def results_csv(results: Mapping[str, Mapping[str, Any]]) -> str:
    """CSV, one row per policy, columns ``policy`` and :data:`AGGREGATE_KEYS` (full precision)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["policy", *AGGREGATE_KEYS])
    for name, row in results.items():
        writer.writerow([name, *(repr(row[k]) if isinstance(row[k], float) else row[k] for k in AGGREGATE_KEYS)])
    return buf.getvalue()


def write_results(
    results: Mapping[str, Mapping[str, Any]], out_dir: str | Path, meta: Mapping[str, Any] | None = None,
    title: str | None = None,
) -> list[Path]:
    """Write ``results.md``, ``results.csv`` and ``results.json`` into ``out_dir``, each atomically.

    :param meta: extra top-level JSON keys (e.g. episodes, seed, scenario).
    :return: the three paths.
    """
    out = Path(out_dir)
    texts = (results_markdown(results, title), results_csv(results),
             json.dumps(results_json(results, meta), indent=2, allow_nan=False) + "\n")
    paths = [out / name for name in RESULT_FILES]
    for path, text in zip(paths, texts):
        atomic_write_text(path, text)
    return paths


def console_table(results: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Table:
    """The results as a rich table for the console."""
    table = Table(*COLUMNS, title=title)
    for name, row in results.items():
        table.add_row(*_cells(name, row))
    return table


def print_results(results: Mapping[str, Mapping[str, Any]], title: str | None = None,
                  console: Console | None = None) -> None:
    """Print :func:`console_table` (to stderr by default, so that stdout can carry JSON)."""
    (console or Console(stderr=True)).print(console_table(results, title))
