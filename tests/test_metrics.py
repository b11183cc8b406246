"""Episode metrics, aggregation with Wilson intervals, result tables, and the evaluation runner."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
from rich.console import Console

from hctrl_sumo.eval.metrics import EpisodeMetrics, aggregate, episode_metrics, failed_episode, wilson_interval
from hctrl_sumo.eval.table import console_table, write_results


def _step(t0: float, accel: list[float], ttc: list[float], **info):
    n = len(accel)
    t = t0 + 0.1 * np.arange(1, n + 1)
    subs = {"t": t, "x": np.zeros(n), "y": np.zeros(n), "v": np.ones(n), "psi": np.zeros(n),
            "accel": np.asarray(accel, dtype=float), "steer": np.zeros(n), "ttc": np.asarray(ttc, dtype=float)}
    base = {"crashed": False, "completed": False, "progress": 0.5, "controller": 0, "speed": 1.0, "failure": None,
            "rewards": {}}
    return {**base, **info, "substeps": subs}


def test_episode_metrics_by_hand():
    a1 = [1.0] * 5 + [-2.0] * 5  # one jump of -3 m/s^2 in 0.1 s
    a2 = [-4.0] * 10  # a jump of -2 at the boundary, then constant
    infos = [_step(0.0, a1, [np.inf] * 4 + [3.0, 2.5, 2.0, 2.2, np.inf, np.inf]),
             _step(1.0, a2, [1.5] + [np.inf] * 9, completed=True, progress=1.0)]
    m = episode_metrics(4, 104, [0.25, 1.5], infos)
    assert (m.episode, m.seed, m.steps, m.completed, m.crashed, m.failed) == (4, 104, 2, True, False, False)
    assert m.episode_return == pytest.approx(1.75)
    assert m.duration == pytest.approx(2.0) and m.time_to_complete == pytest.approx(2.0)
    assert m.min_ttc == 1.5 and m.peak_decel == 4.0 and m.progress == 1.0 and m.reason == "completed"
    # jerks: 19 differences, two non-zero: -3/0.1 = -30 and -2/0.1 = -20
    assert m.rms_jerk == pytest.approx(math.sqrt((30.0**2 + 20.0**2) / 19))


def test_collision_mid_step_and_time_limit():
    infos = [_step(0.0, [0.0] * 10, [np.inf] * 10),
             _step(1.0, [-1.0, -1.0, -1.0], [0.4, 0.2, 0.0], crashed=True, failure="collision")]
    m = episode_metrics(0, 0, [0.1, -1.0], infos)
    assert m.crashed and not m.completed and m.time_to_complete is None and m.reason == "collision"
    assert m.duration == pytest.approx(1.3) and m.min_ttc == 0.0 and m.peak_decel == 1.0
    timeout = episode_metrics(1, 1, [0.0], [_step(0.0, [0.5] * 10, [np.inf] * 10)], truncated=True)
    assert timeout.reason == "time limit" and timeout.peak_decel == 0.0 and timeout.min_ttc == math.inf


def test_wilson_interval_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(95, 100) == pytest.approx((0.88825, 0.97846), abs=1e-5)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def _episode(i, **kw):
    base = dict(episode=i, seed=i, reason="x", episode_return=float(i), steps=5, duration=5.0, progress=1.0,
                min_ttc=float(i + 1), peak_decel=float(i), rms_jerk=1.0)
    return EpisodeMetrics(**{**base, **kw})


def test_aggregate_leaves_failed_episodes_out_of_the_rates():
    eps = [_episode(0, crashed=True), _episode(1, completed=True, time_to_complete=10.0),
           _episode(2, completed=True, time_to_complete=20.0, min_ttc=math.inf), _episode(3),
           failed_episode(4, 4, "simulation error: libsumo died", steps=2)]
    row = aggregate(eps)
    assert (row["episodes"], row["failed"]) == (5, 1)
    assert row["collision_rate"] == 0.25 and row["completion_rate"] == 0.5
    assert (row["collision_ci_low"], row["collision_ci_high"]) == pytest.approx(wilson_interval(1, 4))
    assert row["avg_return"] == 1.5 and row["mean_time_to_complete"] == 15.0
    assert row["min_ttc_median"] == 3.0 and row["min_ttc_min"] == 1.0  # median of 1, 2, inf, 4
    assert row["peak_decel_mean"] == 1.5 and row["peak_decel_max"] == 3.0
    assert row["failures"] == {"simulation error: libsumo died": 1}
    nothing = aggregate([failed_episode(0, 0, "boom")])
    assert math.isnan(nothing["collision_rate"]) and nothing["failed"] == 1


def test_episode_json_round_trip_keeps_infinity():
    e = _episode(2, min_ttc=math.inf)
    text = json.dumps(e.to_json(), allow_nan=False)
    assert EpisodeMetrics.from_json(json.loads(text)) == e


def test_tables_in_three_formats(tmp_path):
    results = {"hctrl:m.zip": aggregate([_episode(0, completed=True, time_to_complete=9.0), _episode(1)]),
               "cilqr:9": aggregate([_episode(0, crashed=True, min_ttc=math.inf)])}
    paths = write_results(results, tmp_path, meta={"episodes": 2, "seed": 0})
    assert [p.name for p in paths] == ["results.md", "results.csv", "results.json"]
    data = json.loads((tmp_path / "results.json").read_text())
    assert list(data["policies"]) == ["hctrl:m.zip", "cilqr:9"] and data["seed"] == 0
    h = data["policies"]["hctrl:m.zip"]
    assert (h["avg_return"], h["completion_rate"], h["collision_rate"]) == (0.5, 0.5, 0.0)
    assert data["policies"]["cilqr:9"]["min_ttc_median"] is None  # inf: never on a collision course
    assert data["policies"]["cilqr:9"]["mean_time_to_complete"] is None
    rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert [r["policy"] for r in rows] == ["hctrl:m.zip", "cilqr:9"] and float(rows[1]["collision_rate"]) == 1.0
    md = (tmp_path / "results.md").read_text().splitlines()
    assert len(md) == 4 and md[2].startswith("| hctrl:m.zip | 0.50 | 0.00 [0.00, 0.66] | 0.50 [0.09, 0.91] | 9.0 |")
    buf = io.StringIO()
    Console(file=buf, width=250).print(console_table(results))
    assert "│ cilqr:9     │ 0.00       │ 1.00 [0.21, 1.00]" in buf.getvalue()
