"""What an evaluation prints through a pipe (80 columns): lines that fit, broken only between phrases.

``hctrl demo`` piped to a file used to end a paired line with ``... 0 / 3 / 17 · 20`` and put ``episodes`` on a
line of its own.
"""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = r"""
from hctrl_sumo.eval.metrics import EpisodeMetrics, aggregate
from hctrl_sumo.eval.paired import paired_comparison
from hctrl_sumo.eval.table import print_results

names = ["hctrl:/home/someone/experiments/roundabout/seed-2/model.zip", "cilqr:3", "cilqr:9", "random", "sumo"]
episodes = {
    name: [EpisodeMetrics(episode=i, seed=i, reason="x", episode_return=float((i * (k + 3)) % 7) - 2.5, steps=5,
                          duration=5.0, progress=1.0, min_ttc=1.0 + i, peak_decel=2.0, rms_jerk=1.0,
                          completed=i % 3 == 0, crashed=i % 5 == 1, time_to_complete=12.5 if i % 3 == 0 else None)
           for i in range(20)]
    for k, name in enumerate(names)}
results = {name: aggregate(eps) for name, eps in episodes.items()}
print_results(results, title="roundabout (20 episodes, seed 0)", paired=paired_comparison(episodes, "cilqr:9"))
"""


def _printed() -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, timeout=120, check=True)
    return proc.stderr.splitlines()


def test_piped_summary_fits_80_columns_and_breaks_only_between_phrases():
    lines = _printed()
    assert lines and max(len(line) for line in lines) <= 80, max(lines, key=len)
    counted = [line for line in lines if "better / worse / tied" in line]
    # five policies and the per-episode best of the fixed controllers, each in return and in discounted return
    assert sum(line.startswith("  return − reference") for line in counted) == 6
    assert sum(line.startswith("  discounted (γ = 0.95) − reference") for line in counted) == 6
    for line in counted:  # the counts stay with their label, and the episodes with their number
        assert line.rstrip().split("tied ")[1].count("/") == 2
    assert sum(line.strip() == "20 episodes" or line.rstrip().endswith("· 20 episodes") for line in lines) == 6
    phrases = ("return ", "collision ", "completion ", "time to complete ", "min TTC ", "episodes (failed) ",
               "peak decel ", "RMS jerk ", "return − reference ", "better / worse / tied ", "discounted ",
               "time to complete − reference ", "sooner / later / tied ", "both completed ")
    for line in lines:  # every indented line is whole phrases joined by ' · ', each starting with its label
        if line.startswith("  "):
            assert all(part.startswith(phrases) or part[0].isdigit() for part in line.strip().split(" · ")), line
