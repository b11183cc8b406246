"""The converted-network cache, and recording from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hctrl_sumo.cli import main
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.errors import MapError
from hctrl_sumo.paths import MAPS_DIR
from hctrl_sumo.sim.network import network_for, network_key


def test_network_is_converted_once_and_keyed_by_the_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HCTRL_CACHE_DIR", str(tmp_path / "cache"))
    osm = tmp_path / "x.osm"
    osm.write_bytes((MAPS_DIR / "hctrl_intersection.osm").read_bytes())
    first = network_for(osm)
    assert first.net.is_file() and first.lanes.is_file()
    assert first.net.parent.parent == tmp_path / "cache" / "networks"
    assert first.lanelet_lanes() and all(isinstance(k, int) for k in first.lanelet_lanes())
    stamp = first.net.stat().st_mtime_ns
    again = network_for(osm)
    assert again.net == first.net and again.net.stat().st_mtime_ns == stamp  # not converted again
    osm.write_bytes(osm.read_bytes().replace(b"</osm>", b"<!-- edited --></osm>"))
    assert network_key(osm) != first.net.parent.name.rsplit("-", 1)[1]
    assert network_for(osm).net.parent != first.net.parent
    with pytest.raises(MapError, match="map file not found"):
        network_for(tmp_path / "none.osm")


def test_a_network_that_misses_a_conversion_guarantee_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """A network whose conversion report has problems is never used: one line naming the map and the first
    problem, exit 2, on the first conversion and from the cache alike."""
    from hctrl_sumo.maps import convert as convert_module

    monkeypatch.setenv("HCTRL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(convert_module, "MAX_CENTERLINE_DEVIATION_M", 0.0)
    argv = ["replay", "--scenario", "intersection", "--track-file", "0", "--frames", "1:3", "--json"]
    for attempt in ("converted", "cached"):
        assert main(argv) == 2, attempt
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.count("\n") == 1, (attempt, captured.err)
        assert str(MAPS_DIR / "hctrl_intersection.osm") in captured.err and "from its SUMO lanes" in captured.err
    # The cached report is judged by today's guarantees: the same network, within the real bound, is used.
    monkeypatch.undo()
    monkeypatch.setenv("HCTRL_CACHE_DIR", str(tmp_path / "cache"))
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["vehicles"] > 0


def test_cli_record_writes_recordings_and_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rec"
    code = main(["scenarios", "record", "--scenario", "intersection", "--seed", "7", "--count", "2",
                 "--duration", "20", "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["command"] == "hctrl scenarios record --scenario intersection --seed 7 --count 2 --duration 20"
    assert [r["seed"] for r in summary["recordings"]] == [7, 8]
    for name in ("vehicle_tracks_000.csv", "vehicle_tracks_001.csv"):
        tracks = load_tracks(out / name)
        assert (tracks.first_frame, tracks.last_frame) == (1, 200)
    assert json.loads((out / "recordings.json").read_text()) == summary
    assert (out / "vehicle_tracks_000.csv").read_bytes() != (out / "vehicle_tracks_001.csv").read_bytes()
