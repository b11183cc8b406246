"""The results table (the paper's Table I and more): Markdown, CSV and JSON files, and a console table.

``results`` maps a policy's name (as written on the command line) to its :func:`~hctrl_sumo.eval.metrics.aggregate`
row. JSON: ``{"policies": {NAME: {"avg_return", "collision_rate", "completion_rate", ...}}, ...meta}``, with
undefined values (nan, and inf for a time-to-collision never reached) as ``null``.

With a paired comparison (:func:`~hctrl_sumo.eval.paired.paired_comparison`), the JSON gets its ``paired`` object,
the CSV its columns ``paired_reference``, ``return_diff`` (with ``_ci_low``, ``_ci_high``), ``better``, ``worse``,
``tied`` and ``paired_episodes``, and the Markdown a second table, with the per-episode best fixed controller
(``oracle``) as its last row.

Each policy's return discounted at its gamma (the objective training maximises) and, paired, the discounted return
and the time to complete against the reference's come after those: the CSV's columns
:data:`~hctrl_sumo.eval.metrics.OBJECTIVE_KEYS` and :data:`CSV_OBJECTIVE_PAIRED_KEYS` after every column above,
the paired JSON rows' ``discounted_return`` and ``time_to_complete`` objects, the Markdown tables' last columns and
the notes under them (which gamma; which policies' discounted returns the journals cannot give).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rich.cells import cell_len
from rich.console import Console
from rich.table import Table
from rich.text import Text

from hctrl_sumo.eval.metrics import AGGREGATE_KEYS, OBJECTIVE_KEYS
from hctrl_sumo.eval.paired import ORACLE_NAME
from hctrl_sumo.fileio import atomic_write_texts, json_text

RESULT_FILES = ("results.md", "results.csv", "results.json")


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_value(x) for k, x in v.items()}
    return v


def results_json(results: Mapping[str, Mapping[str, Any]], meta: Mapping[str, Any] | None = None,
                 paired: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON object of the results: ``{"policies": {...}, **meta}`` (and ``"paired"`` when given) with
    non-finite numbers as null."""
    out = {"policies": {name: _json_value(dict(row)) for name, row in results.items()}, **(meta or {})}
    if paired is not None:
        out["paired"] = {"reference": paired["reference"],
                         "policies": {n: _json_value(dict(r)) for n, r in paired["policies"].items()},
                         "oracle": None if paired["oracle"] is None else _json_value(dict(paired["oracle"]))}
    return out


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
    "Discounted return",
)
"""The results table's columns; the last one's heading names its gamma (:func:`_columns`)."""


def _gammas(rows: Any) -> set[float]:
    return {row["gamma"] for row in rows if row.get("gamma") is not None}


def _discount(gammas: set[float]) -> str:
    """The heading's gamma where every row has the same one; else each cell names its own."""
    return f" (γ = {next(iter(gammas)):g})" if len(gammas) == 1 else ""


def _columns(results: Mapping[str, Mapping[str, Any]]) -> tuple[str, ...]:
    return (*COLUMNS[:-1], COLUMNS[-1] + _discount(_gammas(results.values())))


def _discounted_cell(text: str, gamma: Any, gammas: set[float]) -> str:
    return text if len(gammas) == 1 or gamma is None else f"{text} (γ {gamma:g})"


def _cells(name: str, row: Mapping[str, Any], gammas: set[float] = frozenset()) -> list[str]:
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
        _discounted_cell(_num(row.get("avg_discounted_return")), row.get("gamma"), gammas),
    ]


PAIRED_COLUMNS = ("Policy", "Return − reference [95% CI]", "Better / worse / tied", "Paired episodes",
                  "Discounted return − reference [95% CI]", "Better / worse / tied",
                  "Time to complete − reference (s) [95% CI]", "Sooner / later / tied",
                  "Both completed (only policy / only reference)")
"""The paired table's columns; the discounted return's heading names its gamma (:func:`_paired_columns`)."""


def _paired_columns(paired: Mapping[str, Any]) -> tuple[str, ...]:
    gammas = _gammas(r["discounted_return"] for _, r in _paired_items(paired))
    return (*PAIRED_COLUMNS[:4], f"Discounted return{_discount(gammas)} − reference [95% CI]", *PAIRED_COLUMNS[5:])


def _interval(row: Mapping[str, Any]) -> str:
    return f"{_num(row['mean_diff'])} [{_num(row['ci_low'])}, {_num(row['ci_high'])}]"


def _paired_cells(name: str, row: Mapping[str, Any], gammas: set[float]) -> list[str]:
    d, t = row["discounted_return"], row["time_to_complete"]
    return [name, _interval(row), f"{row['better']} / {row['worse']} / {row['tied']}", str(row["episodes"]),
            _discounted_cell(_interval(d), d["gamma"], gammas), f"{d['better']} / {d['worse']} / {d['tied']}",
            _interval(t), f"{t['sooner']} / {t['later']} / {t['tied']}",
            f"{t['episodes']} ({t['policy_only']} / {t['reference_only']})"]


def _paired_items(paired: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    """The paired table's rows by name: every policy, then the per-episode best fixed controller where there is one."""
    oracle = [] if paired["oracle"] is None else [(ORACLE_NAME, paired["oracle"])]
    return [*paired["policies"].items(), *oracle]


def _paired_rows(paired: Mapping[str, Any]) -> list[list[str]]:
    items = _paired_items(paired)
    gammas = _gammas(r["discounted_return"] for _, r in items)
    return [_paired_cells(name, row, gammas) for name, row in items]


def _notes(results: Mapping[str, Mapping[str, Any]], paired: Mapping[str, Any] | None) -> list[str]:
    """What the discounted return and the paired time to complete are, and where the former is not known."""
    notes = ["Discounted return: the sum of each coordinator step's reward times γ to the power of the step, the "
             "objective training maximises; γ is a model's own (its run spec's, saved in the model), and for the "
             "other policies the models' γ where they agree, else the default run spec's."]
    lacking = [f"{name} ({row['discounted_missing']} of {row['episodes'] - row['failed']})"
               for name, row in results.items() if row.get("discounted_missing")]
    if lacking:
        notes.append("Not derivable (episodes journaled without their per-step rewards, shown as -): "
                     f"{', '.join(lacking)}; evaluate into a new --out to measure it.")
    if paired is not None:
        notes.append("Time to complete − reference: paired on the episodes both completed (negative: sooner); "
                     "in brackets, the episodes only the policy / only the reference completed.")
    return notes


def _markdown_table(columns: tuple[str, ...], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(columns) + " |",
             "|" + "|".join("---" if i == 0 else "---:" for i in range(len(columns))) + "|"]
    return lines + ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in rows]


def results_markdown(results: Mapping[str, Mapping[str, Any]], title: str | None = None,
                     paired: Mapping[str, Any] | None = None) -> str:
    """A Markdown table, one row per policy; with ``paired``, a second table of each policy against its
    reference (paired bootstrap intervals of the return, the discounted return and the time to complete, episodes
    better / worse / tied); then notes on what the discounted return and the paired time are."""
    lines = [f"## {title}", ""] if title else []
    gammas = _gammas(results.values())
    lines += _markdown_table(_columns(results), [_cells(name, row, gammas) for name, row in results.items()])
    if paired is not None:
        lines += ["", f"### Paired against {paired['reference']} (same episodes)", ""]
        lines += _markdown_table(_paired_columns(paired), _paired_rows(paired))
    lines += ["", *_notes(results, paired)]
    return "\n".join(lines) + "\n"


CSV_PAIRED_KEYS = {"return_diff": "mean_diff", "return_diff_ci_low": "ci_low", "return_diff_ci_high": "ci_high",
                   "better": "better", "worse": "worse", "tied": "tied", "paired_episodes": "episodes"}
"""CSV column -> key of a paired row."""
CSV_OBJECTIVE_PAIRED_KEYS = {
    "discounted_return_diff": ("discounted_return", "mean_diff"),
    "discounted_return_diff_ci_low": ("discounted_return", "ci_low"),
    "discounted_return_diff_ci_high": ("discounted_return", "ci_high"),
    "discounted_better": ("discounted_return", "better"), "discounted_worse": ("discounted_return", "worse"),
    "discounted_tied": ("discounted_return", "tied"), "discounted_paired_episodes": ("discounted_return", "episodes"),
    "discounted_missing_pairs": ("discounted_return", "missing"),
    "time_diff": ("time_to_complete", "mean_diff"), "time_diff_ci_low": ("time_to_complete", "ci_low"),
    "time_diff_ci_high": ("time_to_complete", "ci_high"), "sooner": ("time_to_complete", "sooner"),
    "later": ("time_to_complete", "later"), "time_tied": ("time_to_complete", "tied"),
    "both_completed": ("time_to_complete", "episodes"),
    "completed_policy_only": ("time_to_complete", "policy_only"),
    "completed_reference_only": ("time_to_complete", "reference_only"),
}
"""CSV column -> (measure, key) of a paired row's discounted-return and time-to-complete rows."""


def _csv_value(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def results_csv(results: Mapping[str, Mapping[str, Any]], paired: Mapping[str, Any] | None = None) -> str:
    """CSV, one row per policy, columns ``policy`` and :data:`AGGREGATE_KEYS` (full precision), then with
    ``paired`` the reference and :data:`CSV_PAIRED_KEYS`, then :data:`~hctrl_sumo.eval.metrics.OBJECTIVE_KEYS`
    and with ``paired`` :data:`CSV_OBJECTIVE_PAIRED_KEYS` (each added after the columns there were before it)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    extra = ["paired_reference", *CSV_PAIRED_KEYS] if paired is not None else []
    later = [*OBJECTIVE_KEYS, *(CSV_OBJECTIVE_PAIRED_KEYS if paired is not None else ())]
    writer.writerow(["policy", *AGGREGATE_KEYS, *extra, *later])
    for name, row in results.items():
        cells = [name, *(_csv_value(row[k]) for k in AGGREGATE_KEYS)]
        if paired is not None:
            prow = paired["policies"][name]
            cells += [paired["reference"], *(_csv_value(prow[k]) for k in CSV_PAIRED_KEYS.values())]
        cells += [_csv_value(row[k]) for k in OBJECTIVE_KEYS]
        if paired is not None:
            cells += [_csv_value(prow[m][k]) for m, k in CSV_OBJECTIVE_PAIRED_KEYS.values()]
        writer.writerow(cells)
    return buf.getvalue()


def write_results(
    results: Mapping[str, Mapping[str, Any]], out_dir: str | Path, meta: Mapping[str, Any] | None = None,
    title: str | None = None, paired: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Write ``results.md``, ``results.csv`` and ``results.json`` into ``out_dir``, each atomically, as one set
    (:func:`~hctrl_sumo.fileio.atomic_write_texts`: a Ctrl-C meanwhile takes effect once all three are written).

    :param meta: extra top-level JSON keys (e.g. episodes, seed, scenario).
    :param paired: a :func:`~hctrl_sumo.eval.paired.paired_comparison` to add, or ``None``.
    :return: the three paths.
    """
    out = Path(out_dir)
    texts = (results_markdown(results, title, paired), results_csv(results, paired),
             json_text(results_json(results, meta, paired), indent=2) + "\n")
    return atomic_write_texts({out / name: text for name, text in zip(RESULT_FILES, texts)})


def console_table(results: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Table:
    """The results as a rich table for the console: every column of the written tables."""
    gammas = _gammas(results.values())
    return _rich_table(_columns(results), [_cells(name, row, gammas) for name, row in results.items()], title)


COMPACT_COLUMNS = ("Policy", "Return", "Collision", "Completion", "Time (s)", "Episodes")
"""The console's columns where the full table is wider than the terminal (the rest are in the written tables)."""


def _compact_cells(name: str, row: Mapping[str, Any]) -> list[str]:
    return [name, _num(row["avg_return"]), _num(row["collision_rate"]), _num(row["completion_rate"]),
            _num(row["mean_time_to_complete"], 1), f"{row['episodes']} ({row['failed']})"]


def compact_table(results: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Table:
    """The results as a narrower rich table: :data:`COMPACT_COLUMNS`, rates without their intervals."""
    return _rich_table(COMPACT_COLUMNS, [_compact_cells(name, row) for name, row in results.items()], title,
                       caption="95% intervals, discounted return, TTC, deceleration and jerk: in results.md")


def _rich_table(columns: tuple[str, ...], rows: list[list[str]], title: str | None,
                caption: str | None = None) -> Table:
    # every column as wide as its widest cell: nothing wraps or is cut (a policy's name is the row's identity)
    table = Table(title=title, caption=caption)
    for i, column in enumerate(columns):
        width = max(cell_len(text) for text in (column, *(cells[i] for cells in rows)))
        table.add_column(column, no_wrap=True, min_width=width, justify="left" if i == 0 else "right")
    for cells in rows:
        table.add_row(*cells)
    return table


def _table_width(table: Table) -> int:
    """Columns a table takes with every column at its minimum width (cells padded by one each side, borders)."""
    return sum(int(c.min_width or 0) + 2 for c in table.columns) + len(table.columns) + 1


def _phrase_lines(phrases: list[str], width: int, indent: str = "  ") -> list[Text]:
    """``phrases`` joined by `` · `` after ``indent`` on lines of at most ``width`` columns: a line breaks only
    between two phrases, so that a figure never stands apart from what it counts."""
    lines: list[str] = []
    for phrase in phrases:
        if lines and cell_len(f"{lines[-1]} · {phrase}") <= width:
            lines[-1] = f"{lines[-1]} · {phrase}"
        else:
            lines.append(indent + phrase)
    return [Text(line) for line in lines]


def _blocks(results: Mapping[str, Mapping[str, Any]], title: str | None, width: int) -> list[Text]:
    """One block per policy: its full name on a line of its own, then its figures, phrase by phrase."""
    lines = [Text(title, style="italic")] if title else []
    for name, row in results.items():
        c = _cells(name, row)
        lines.append(Text(name, style="bold", overflow="fold"))
        lines += _phrase_lines([f"return {c[1]}", f"discounted {c[9].split(' (γ')[0]} (γ = {row['gamma']:g})",
                                f"collision {c[2]}", f"completion {c[3]}"], width)
        lines += _phrase_lines([f"time to complete {c[4]} s", f"min TTC {c[5]} s", f"episodes (failed) {c[8]}"],
                               width)
        lines += _phrase_lines([f"peak decel {c[6]} m/s²", f"RMS jerk {c[7]} m/s³"], width)
    return lines


def print_results(results: Mapping[str, Mapping[str, Any]], title: str | None = None,
                  console: Console | None = None, paired: Mapping[str, Any] | None = None) -> None:
    """Print the results (to stderr by default, so that stdout can carry JSON), and the paired comparison's
    table when given, never cutting a policy's name.

    Each table is printed whole where it fits the console's width (a file or pipe counts 80 columns, or
    ``COLUMNS``); else the results with :func:`compact_table`'s fewer columns; else one block per policy.
    """
    console = console or Console(stderr=True)
    _print_fitting(console, (console_table(results, title), compact_table(results, title)),
                   _blocks(results, title, console.width))
    if paired is not None:
        title = f"paired against {paired['reference']}"
        rows = _paired_rows(paired)
        blocks = [Text(title, style="italic")]
        for (name, row), cells in zip(_paired_items(paired), rows):
            _, diff, counts, episodes, _, d_counts, time, t_counts, completed = cells
            d = row["discounted_return"]
            blocks.append(Text(name, style="bold", overflow="fold"))
            blocks += _phrase_lines([f"return − reference {diff}", f"better / worse / tied {counts}",
                                     f"{episodes} episodes"], console.width)
            blocks += _phrase_lines([f"discounted (γ = {d['gamma']:g}) − reference {_interval(d)}",
                                     f"better / worse / tied {d_counts}"], console.width)
            blocks += _phrase_lines([f"time to complete − reference {time} s", f"sooner / later / tied {t_counts}",
                                     f"both completed {completed} (only policy / only reference)"], console.width)
        _print_fitting(console, (_rich_table(_paired_columns(paired), rows, title),), blocks)


def _print_fitting(console: Console, tables: tuple[Table, ...], blocks: list[Text]) -> None:
    """The first of ``tables`` that fits the console's width, else the ``blocks``, line by line."""
    for table in tables:
        if _table_width(table) <= console.width:
            console.print(table)
            return
    for line in blocks:
        console.print(line)
