"""SUMO-driven traffic against its recording, as ``hctrl replay --agents reactive --json`` reports it: its fields,
the stop-line stop shares overall and per route, and the figures on the real all-way-stop intersection and the FT
roundabout."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hctrl_sumo.cli import main

RUN_FIELDS = {"agents", "frames", "vehicles", "position_error_m", "missing_vehicle_frames", "collisions",
              "sim_steps_per_s", "bare_sumo_steps_per_s", "arrived", "arrived_on_time", "arrived_on_time_share",
              "travel_time_ratio", "free_travel_time_ratio", "held_at_exit", "unmatched_tracks", "teleports", "routes"}
"""What the command reported before the stop-line shares came."""
ROUTE_FIELDS = {"vehicles", "arrived", "arrived_on_time", "arrived_on_time_share", "travel_time_ratio",
                "free_travel_time_ratio", "held_at_exit"}


def _replay(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["replay", "--agents", "reactive", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def _share_ok(share: dict, vehicles: int) -> None:
    assert share["vehicles"] == vehicles
    assert 0.0 <= share["recorded"] <= 1.0 and 0.0 <= share["sumo"] <= 1.0


def test_reactive_json_keeps_its_fields_and_adds_stop_line_shares_per_route(capsys: pytest.CaptureFixture[str]) -> None:
    report = _replay(capsys, "--scenario", "intersection", "--track-file", "0", "--frames", "1:900")
    assert RUN_FIELDS <= set(report) and set(report) - RUN_FIELDS == {"stop_line_stop_share"}
    _share_ok(report["stop_line_stop_share"], report["vehicles"])
    assert sum(r["vehicles"] for r in report["routes"].values()) == report["vehicles"]
    for name, route in report["routes"].items():
        assert set(route) - ROUTE_FIELDS == {"stop_line_stop_share"} and ROUTE_FIELDS <= set(route), name
        _share_ok(route["stop_line_stop_share"], route["vehicles"])
    # The bundled recording is SUMO's own drivers: they stop at the map's stop lines as often as recorded.
    share = report["stop_line_stop_share"]
    assert share["recorded"] > 0.1 and abs(share["sumo"] - share["recorded"]) <= 0.05, share


def test_sumo_drivers_stop_at_the_all_way_stops_and_take_as_long_as_people(
        interaction_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = _replay(capsys, "--dataset-dir", str(interaction_dir), "--scenario", "DR_USA_Intersection_MA",
                     "--track-file", "4")
    assert report["vehicles"] == 100 and report["collisions"] == 0 and report["teleports"] == 0
    assert report["arrived_on_time_share"] >= 0.95
    # Rolling through the all-way stops, SUMO's drivers took 0.82 of the people's time; stopping, as long.
    assert 0.9 <= report["travel_time_ratio"]["median"] <= 1.1, report["travel_time_ratio"]
    share = report["stop_line_stop_share"]
    assert share["recorded"] >= 0.4 and share["sumo"] >= share["recorded"], share


def test_ft_roundabout_drives_near_its_recorded_times(interaction_dir: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    report = _replay(capsys, "--dataset-dir", str(interaction_dir), "--scenario", "DR_USA_Roundabout_FT",
                     "--track-file", "1")
    assert report["vehicles"] == 134 and report["collisions"] == 0 and report["teleports"] == 0
    # Once 1.53 of the recorded times, with 0.69 of the vehicles on time (queues behind its entries and exits).
    assert 0.9 <= report["travel_time_ratio"]["median"] <= 1.1, report["travel_time_ratio"]
    assert report["arrived_on_time_share"] >= 0.9
