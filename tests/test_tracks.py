"""INTERACTION track files: loading, validation messages, frame look-up, writing."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from hctrl_sumo.cli import main
from hctrl_sumo.dataset.scenario import bundled_names, dataset_scenarios, load_scenario
from hctrl_sumo.dataset.tracks import PEDESTRIAN_COLUMNS, VEHICLE_COLUMNS, load_tracks
from hctrl_sumo.dataset.writer import TrackRecorder, write_tracks
from hctrl_sumo.errors import TrackFileError
from hctrl_sumo.paths import MAPS_DIR, SCENARIOS_DIR
from hctrl_sumo.sim.network import network_for

HEADER = ",".join(VEHICLE_COLUMNS)
ROWS = [
    "2,3,300,car,10.0,5.0,1.0,0.0,0.0,4.5,1.8",
    "2,4,400,car,10.1,5.0,1.0,0.0,0.0,4.5,1.8",
    "1,1,100,car,1.0,2.5,10.0,0.0,0.0,4.0,1.8",
    "1,2,200,car,2.0,2.5,10.0,0.0,0.0,4.0,1.8",
    "1,3,300,car,3.0,2.5,10.0,0.0,0.1,4.0,1.8",
]


def _write(tmp_path: Path, rows: list[str], header: str = HEADER, name: str = "vehicle_tracks_000.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


def test_load_sorts_and_indexes(tmp_path: Path) -> None:
    t = load_tracks(_write(tmp_path, ROWS))
    assert t.kind == "vehicle" and len(t) == 5
    assert t.track_id.tolist() == [1, 1, 1, 2, 2]
    assert t.frame_id.tolist() == [1, 2, 3, 3, 4]
    assert t.track_ids.tolist() == [1, 2]
    assert t.starts.tolist() == [0, 3] and t.stops.tolist() == [3, 5]
    assert (t.first_frame, t.last_frame) == (1, 4)
    f3 = t.frame(3)
    assert f3.track_id.tolist() == [1, 2]
    assert f3.x.tolist() == [3.0, 10.0] and f3.psi_rad.tolist() == [0.1, 0.0]
    assert f3.speed.tolist() == [10.0, 1.0]
    assert len(t.frame(0)) == 0 and len(t.frame(99)) == 0
    assert t.x[t.track_rows(2)].tolist() == [10.0, 10.1]
    sub = t.select_frames(2, 3)
    assert sub.frame_id.tolist() == [2, 3, 3] and sub.first_frame == 2


def test_round_trip_exact_and_rounded(tmp_path: Path) -> None:
    src = _write(tmp_path, [r.replace("10.1,", "10.123456789012,") for r in ROWS])
    t = load_tracks(src)
    out = tmp_path / "out" / "vehicle_tracks_001.csv"
    write_tracks(out, t)
    back = load_tracks(out)
    for c in VEHICLE_COLUMNS:
        assert np.array_equal(getattr(t, c), getattr(back, c)), c
    write_tracks(out, t, decimals=3)
    rounded = load_tracks(out)
    assert np.max(np.abs(rounded.x - t.x)) <= 5e-4
    assert "10.123," in out.read_text()
    assert not list(out.parent.glob(".*.tmp")), "the atomic writer leaves no temporary file"


def test_recorder_writes_a_loadable_recording(tmp_path: Path) -> None:
    rec = TrackRecorder()
    for f in range(1, 6):
        rec.add(7, f, x=0.5 * f, y=1.0, vx=5.0, vy=0.0, psi_rad=0.0, length=4.4, width=1.8)
    for f in range(3, 5):
        rec.add(3, f, x=-1.0, y=-2.0 * f, vx=0.0, vy=-20.0, psi_rad=-np.pi / 2, length=5.0, width=2.0)
    with pytest.raises(ValueError, match="does not follow"):
        rec.add(3, 7, x=0, y=0, vx=0, vy=0, psi_rad=0, length=4, width=2)
    out = tmp_path / "rec.csv"
    rec.write(out)
    t = load_tracks(out)
    assert t.track_ids.tolist() == [3, 7]
    assert t.timestamp_ms.tolist() == [300, 400, 100, 200, 300, 400, 500]
    assert t.frame(3).y.tolist() == [-6.0, 1.0]
    assert t.psi_rad[0] == pytest.approx(-np.pi / 2, abs=5e-4)


def test_pedestrian_file_loads_and_writes_eight_columns(tmp_path: Path) -> None:
    rows = ["1,1,100,pedestrian/bicycle,1.0,1.0,0.0,1.0", "1,2,200,pedestrian/bicycle,1.0,1.1,0.0,0.0",
            "1,3,300,pedestrian/bicycle,1.0,1.1,0.0,0.0"]
    p = _write(tmp_path, rows, header=",".join(PEDESTRIAN_COLUMNS), name="pedestrian_tracks_000.csv")
    t = load_tracks(p)
    assert t.kind == "pedestrian"
    # Standing still keeps the last moving heading (north).
    assert t.psi_rad.tolist() == pytest.approx([np.pi / 2] * 3)
    out = tmp_path / "pedestrian_tracks_001.csv"
    write_tracks(out, t)
    assert out.read_text().splitlines()[0] == ",".join(PEDESTRIAN_COLUMNS)
    assert load_tracks(out).y.tolist() == [1.0, 1.1, 1.1]


@pytest.mark.parametrize(
    ("header", "rows", "line", "column", "words"),
    [
        (HEADER.replace(",vy", ""), [r.rsplit(",", 1)[0] for r in ROWS], 1, "vy", "missing column"),
        (HEADER.replace("psi_rad", "heading"), ROWS, 1, "psi_rad", "missing column"),
        (HEADER, ROWS[:3] + ["1,2,200,car,2.0,abc,10.0,0.0,0.0,4.0,1.8"] + ROWS[4:], 5, "y", "expected a number"),
        (HEADER, ROWS[:1] + ["2,4,400,car,10.1,5.0,nan,0.0,0.0,4.5,1.8"] + ROWS[2:], 3, "vx", "NaN"),
        (HEADER, ROWS[:1] + ["2,4,400,car,10.1,5.0,1.0,,0.0,4.5,1.8"] + ROWS[2:], 3, "vy", "missing"),
        (HEADER, ROWS[:4] + ["1,5,500,car,3.0,2.5,10.0,0.0,0.1,4.0,1.8"], 6, "frame_id", "gap"),
        (HEADER, ROWS[:4] + ["1,2,200,car,3.0,2.5,10.0,0.0,0.1,4.0,1.8"], 6, "frame_id", "repeats"),
        (HEADER, ROWS[:2] + ["1,1,150,car,1.0,2.5,10.0,0.0,0.0,4.0,1.8"] + ROWS[3:], 4, "timestamp_ms", "disagrees"),
        (HEADER, ROWS[:2] + ["1.5,1,100,car,1.0,2.5,10.0,0.0,0.0,4.0,1.8"] + ROWS[3:], 4, "track_id", "integer"),
        (HEADER, ROWS[:1] + ["2,4,400,car,10.1,5.0,1.0,0.0,0.0,4.5,1.8,9"] + ROWS[2:], 3, "12", "fields"),
        (HEADER, ROWS[:1] + [""] + ROWS[1:], 3, "track_id", "missing"),
    ],
)
def test_errors_name_file_line_and_column(
    tmp_path: Path, header: str, rows: list[str], line: int, column: str, words: str
) -> None:
    p = _write(tmp_path, rows, header=header)
    with pytest.raises(TrackFileError) as info:
        load_tracks(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: line {line}, column {column}:"), msg
    assert words in msg, msg


@pytest.mark.parametrize(
    ("column", "value", "words"),
    [
        ("length", "-4.8", "length -4.8 m is outside 0.3 to 25 m (the range for agent type 'car')"),
        ("width", "0", "width 0.0 m is outside 0.3 to 6 m"),
        ("vx", "-80", "above 70 m/s"),
        ("psi_rad", "1e308", "psi_rad 1e+308 is outside -8 pi to 8 pi rad"),
        ("y", "-150", "y -150.0 m is outside -80 to 280 m (the map's extent 20 to 180 m grown by 100 m)"),
    ],
)
def test_physical_range_errors_name_file_line_column_and_range(tmp_path: Path, column: str, value: str,
                                                                words: str) -> None:
    rows = [r.split(",") for r in ROWS]
    rows[3][VEHICLE_COLUMNS.index(column)] = value
    p = _write(tmp_path, [",".join(r) for r in rows])
    with pytest.raises(TrackFileError) as info:
        load_tracks(p, extent=(20.0, 20.0, 180.0, 180.0) if column == "y" else None)
    msg = str(info.value)
    assert msg.startswith(f"{p}: line 5, column {column}: ") and words in msg and "\n" not in msg, msg


def test_headings_are_normalised_and_negative_frames_refused(tmp_path: Path) -> None:
    rows = [r.replace(",0.1,", ",3.142,") for r in ROWS]
    t = load_tracks(_write(tmp_path, rows))
    assert t.psi_rad[2] == pytest.approx(3.142 - 2 * np.pi) and -np.pi < t.psi_rad[2] <= np.pi
    assert t.psi_rad[:2].tolist() == [0.0, 0.0]
    with pytest.raises(TrackFileError, match=r"line 2, column frame_id: frame -1 is negative"):
        load_tracks(_write(tmp_path, ["2,-1,-100,car,10.0,5.0,1.0,0.0,0.0,4.5,1.8", *ROWS[1:]]))


def _strict(text: str) -> dict:
    def refuse(token: str) -> None:
        raise AssertionError(f"{token} in {text!r}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture()
def dataset(tmp_path: Path) -> Path:
    """An INTERACTION-layout folder: the bundled intersection map as scenario X, no recordings yet."""
    root = tmp_path / "data"
    (root / "maps").mkdir(parents=True)
    shutil.copy(MAPS_DIR / "hctrl_intersection.osm", root / "maps" / "X.osm")
    (root / "recorded_trackfiles" / "X").mkdir(parents=True)
    return root


_RECORDED = (SCENARIOS_DIR / "intersection" / "vehicle_tracks_000.csv").read_text().splitlines()[:40]


@pytest.mark.parametrize(
    ("column", "value", "words"),
    [
        ("length", "-4.8", "line 3, column length: length -4.8 m is outside 0.3 to 25 m"),
        ("psi_rad", "1e308", "line 3, column psi_rad: psi_rad 1e+308 is outside -8 pi to 8 pi rad"),
        ("x", "5000", "line 3, column x: x 5000.0 m is outside -80 to 280 m (the map's extent 20 to 180 m"),
    ],
)
def test_replay_and_generate_refuse_unphysical_recordings(dataset: Path, tmp_path: Path, column: str, value: str,
                                                          words: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The values of issue 23 (exit 0 and NaN in --json before): one line, status 2, no output; a position off the
    map is only known to be wrong once the map is, so this goes through the scenario's own readers."""
    lines = [r.split(",") for r in _RECORDED]
    lines[2][VEHICLE_COLUMNS.index(column)] = value
    rec = dataset / "recorded_trackfiles" / "X" / "vehicle_tracks_000.csv"
    rec.write_text("\n".join(",".join(r) for r in lines) + "\n")
    assert main(["replay", "--scenario", "X", "--dataset-dir", str(dataset), "--track-file", "0", "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and f"{rec}: {words}" in err, err
    gen = tmp_path / "generated"
    assert main(["scenarios", "generate", "--scenario", "X", "--dataset-dir", str(dataset), "--out", str(gen)]) == 2
    assert f"{rec}: {words}" in capsys.readouterr().err and not gen.exists()


def test_replay_json_is_strict_for_a_recording_with_wrapped_headings(dataset: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The bundled recordings hold headings of 3.142 rad (pi, rounded up): they load, normalised, and replay."""
    rec = dataset / "recorded_trackfiles" / "X" / "vehicle_tracks_000.csv"
    rec.write_text("\n".join(_RECORDED) + "\n")
    assert ",-3.142," in rec.read_text()
    assert main(["replay", "--scenario", "X", "--dataset-dir", str(dataset), "--track-file", "0", "--json"]) == 0
    report = _strict(capsys.readouterr().out)
    t = load_tracks(rec)
    assert report["frames"] == t.last_frame - t.first_frame + 1 and report["missing_vehicle_frames"] == 0
    assert report["position_error_m"]["max"] < 0.5


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TrackFileError, match="track file not found"):
        load_tracks(tmp_path / "vehicle_tracks_404.csv")


def test_real_recording_loads_fast(interaction_dir: Path) -> None:
    path = interaction_dir / "recorded_trackfiles" / "DR_USA_Roundabout_SR" / "vehicle_tracks_000.csv"
    t0 = time.perf_counter()
    t = load_tracks(path)
    elapsed = time.perf_counter() - t0
    print(f"\n{path.name}: {path.stat().st_size / 1e6:.1f} MB, {len(t)} rows loaded in {elapsed * 1000:.0f} ms")
    assert len(t) == 43189 and t.track_ids.shape[0] == 128
    assert (t.first_frame, t.last_frame) == (1, 3008)
    counts = np.array([len(t.frame(f)) for f in range(t.first_frame, t.last_frame + 1)])
    assert counts.sum() == len(t)


def _load_every_recording(scenario: str, dataset_dir: Path | None = None) -> int:
    sc = load_scenario(scenario, dataset_dir)
    if not sc.available():
        return 0
    extent = network_for(sc.map_path).extent()
    for number in sc.available():
        t = load_tracks(sc.track_file(number), extent)
        assert np.all((t.psi_rad > -np.pi) & (t.psi_rad <= np.pi))
    return len(sc.available())


def test_bundled_recordings_are_inside_every_physical_range() -> None:
    assert sum(_load_every_recording(name) for name in bundled_names()) == 8


def test_real_recordings_are_inside_every_physical_range(interaction_dir: Path) -> None:
    """The bounds refuse no real data: every recording of the dataset folder, against its own map's extent."""
    assert sum(_load_every_recording(name, interaction_dir) for name in dataset_scenarios(interaction_dir)) >= 1
