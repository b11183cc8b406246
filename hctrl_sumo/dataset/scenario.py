"""Scenarios: which map, which recordings, how they split into train and test, where episodes may start.

A scenario comes from one of two places (:func:`load_scenario`):

- a spec in ``scenarios/<name>.toml`` (the bundled ``intersection`` and ``roundabout``), a ``[scenario]`` table
  loaded with :func:`hctrl_sumo.spec.load_spec` into :class:`ScenarioSpec`; paths in it are relative to the
  spec file;
- an INTERACTION dataset folder in its official layout: ``maps/<name>.osm`` and
  ``recorded_trackfiles/<name>/vehicle_tracks_NNN.csv``; its recordings split as the last fifth (at least
  one) for test and the rest for train; a single recording serves both, split in time (test episodes start in
  its last 30 % of frames, training episodes end before them); episodes may start anywhere else.

A spec may also name a scenario of a dataset folder instead of a map (``dataset_scenario = "DR_USA_Roundabout_SR"``,
:class:`DatasetScenarioSpec`): it then sets that scenario's recordings for train and test (by number; the folder's
split where not given), its start-frame window and time limit, and resolves only with a dataset folder
(``--dataset-dir``). ``scenarios/sr_paper.toml`` and ``va_paper.toml`` are the paper's protocol that way.

:meth:`Scenario.fold` is leave-one-recording-out: recording K is the test split, every other recording of the
scenario the training split.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from hctrl_sumo.dataset.tracks import FRAME_S, Tracks
from hctrl_sumo.errors import ScenarioError, TrackFileError
from hctrl_sumo.fileio import check_input
from hctrl_sumo.paths import SCENARIOS_DIR
from hctrl_sumo.spec import load_spec, read_toml

_TRACK_FILE = re.compile(r"^vehicle_tracks_(\d+)\.csv$")
SHARED_TEST_SHARE = 0.3
"""Share of a recording's frames kept for test episodes when that recording serves both splits."""


@dataclass(frozen=True)
class RecordingSpec:
    """How the scenario's bundled recordings were made (``hctrl scenarios record``)."""

    seed: int = field(default=0, metadata={"non_negative": True, "doc": "seed of vehicle_tracks_000; file k has seed + k"})
    count: int = field(default=4, metadata={"min": 1, "doc": "number of recordings"})
    duration_s: float = field(default=300.0, metadata={"positive": True, "doc": "recorded seconds per recording"})
    warmup_s: float = field(default=60.0, metadata={"non_negative": True, "doc": "seconds simulated before recording starts"})
    entry_flow_veh_h: tuple[float, float] = field(default=(250.0, 550.0), metadata={
        "positive": True, "doc": "range (veh/h) of the flow entering at each entry, drawn per entry and recording"})
    lane_speeds: str = field(default="curve", metadata={
        "choices": ("curve", "map"), "doc": "lane speeds the recorded drivers follow: the network's (bounded on "
        "curves) or the map's limits everywhere (how recordings made before curve speeds were driven)"})
    changes: tuple[str, ...] = field(default=(), metadata={
        "doc": "how the recordings changed since they were first made, oldest first (copied into recordings.json)"})


@dataclass(frozen=True)
class ScenarioSpec:
    """The ``[scenario]`` table of ``scenarios/<name>.toml``."""

    name: str = field(metadata={"non_empty": True, "doc": "scenario name (the file's stem)"})
    map: str = field(metadata={"doc": "Lanelet2 map, relative to the spec file"})
    recordings: str = field(metadata={"doc": "folder of vehicle_tracks_NNN.csv, relative to the spec file"})
    train: tuple[int, ...] = field(metadata={"non_empty": True, "non_negative": True, "doc": "track-file numbers for training"})
    test: tuple[int, ...] = field(metadata={"non_empty": True, "non_negative": True, "doc": "track-file numbers for testing"})
    start_frames: tuple[int, int] = field(metadata={"min": 1, "doc": "first and last frame an episode may start at"})
    time_limit_s: float = field(default=50.0, metadata={"positive": True, "doc": "episode time limit (s)"})
    recording: RecordingSpec = field(default_factory=RecordingSpec, metadata={"doc": "how the recordings were made"})

    def __post_init__(self) -> None:
        _check_window(self.start_frames)


def _check_window(start_frames: tuple[int, int] | None) -> None:
    if start_frames is not None and start_frames[0] > start_frames[1]:
        raise ValueError(f"start_frames: first {start_frames[0]} is after last {start_frames[1]}")


@dataclass(frozen=True)
class DatasetScenarioSpec:
    """The ``[scenario]`` table of a spec naming a scenario of a dataset folder (``dataset_scenario``)."""

    name: str = field(metadata={"non_empty": True, "doc": "scenario name (the file's stem)"})
    dataset_scenario: str = field(metadata={
        "non_empty": True, "doc": "scenario of the dataset folder: maps/<it>.osm, recorded_trackfiles/<it>/"})
    train: tuple[int, ...] | None = field(default=None, metadata={
        "non_empty": True, "non_negative": True,
        "doc": "track-file numbers for training (default: the folder's recordings not in test)"})
    test: tuple[int, ...] | None = field(default=None, metadata={
        "non_empty": True, "non_negative": True,
        "doc": "track-file numbers for testing (default: the folder's last fifth, or those not in train)"})
    start_frames: tuple[int, int] | None = field(default=None, metadata={
        "min": 1, "doc": "first and last frame an episode may start at (default: anywhere in the recording)"})
    time_limit_s: float = field(default=50.0, metadata={"positive": True, "doc": "episode time limit (s)"})

    def __post_init__(self) -> None:
        _check_window(self.start_frames)


def track_file_name(number: int) -> str:
    """``vehicle_tracks_NNN.csv`` of a track-file number."""
    return f"vehicle_tracks_{int(number):03d}.csv"


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario.

    :param name: scenario name. :param map_path: its Lanelet2 map. :param recordings_dir: folder of its track files.
    :param train: track-file numbers for training. :param test: for testing.
    :param start_frames: first and last allowed start frame, or ``None`` for anywhere in the recording.
    :param time_limit_s: episode time limit (s). :param spec_path: the TOML it came from (``None`` for a dataset).
    :param recording: how its recordings are made (bundled scenarios only).
    """

    name: str
    map_path: Path
    recordings_dir: Path
    train: tuple[int, ...]
    test: tuple[int, ...]
    start_frames: tuple[int, int] | None
    time_limit_s: float = 50.0
    spec_path: Path | None = None
    recording: RecordingSpec | None = None

    def available(self) -> tuple[int, ...]:
        """Numbers of the track files present in :attr:`recordings_dir`."""
        if not self.recordings_dir.is_dir():
            return ()
        found = (_TRACK_FILE.match(p.name) for p in self.recordings_dir.iterdir())
        return tuple(sorted(int(m.group(1)) for m in found if m))

    def track_file(self, number: int | str) -> Path:
        """The path of track file ``number`` (an integer, ``"003"`` or a file name); it must exist.

        :raises TrackFileError: no such track file (the message lists the ones there are).
        """
        text = str(number)
        m = _TRACK_FILE.match(text)
        if m:
            text = m.group(1)
        if not text.isdigit():
            raise TrackFileError(f"scenario '{self.name}': track file '{number}' is not a number or vehicle_tracks_NNN.csv")
        path = self.recordings_dir / track_file_name(int(text))
        if not path.is_file():
            if path.exists():  # there, but a folder or not a regular file: said as such, not as missing
                check_input(path, TrackFileError, "track file")
            have = ", ".join(f"{k:03d}" for k in self.available()) or "none"
            raise TrackFileError(f"{path}: track file not found (scenario '{self.name}' has: {have})")
        return path

    def pedestrian_file(self, number: int) -> Path | None:
        """``pedestrian_tracks_NNN.csv`` beside track file ``number``, if the recording has one."""
        path = self.recordings_dir / f"pedestrian_tracks_{int(number):03d}.csv"
        return path if path.is_file() else None

    def recordings(self, split: str = "train") -> list[Path]:
        """The track files of ``split`` (``"train"``, ``"test"`` or ``"all"``).

        :raises ScenarioError: an unknown split, or a listed track file that is missing.
        """
        if split not in ("train", "test", "all"):
            raise ScenarioError(f"scenario '{self.name}': unknown split '{split}' (expected train, test or all)")
        numbers = {"train": self.train, "test": self.test, "all": tuple(sorted(set(self.train) | set(self.test)))}[split]
        if not numbers:
            raise ScenarioError(f"scenario '{self.name}': no recordings in {self.recordings_dir}")
        try:
            return [self.track_file(k) for k in numbers]
        except TrackFileError as exc:
            raise ScenarioError(str(exc)) from None

    def fold(self, number: int) -> Scenario:
        """Leave-one-recording-out: track file ``number`` is the test split, the scenario's other recordings
        (of train and test) the training split.

        :raises ScenarioError: ``number`` is not a recording of the scenario, or it has no other one.
        """
        pool = tuple(sorted(set(self.train) | set(self.test)))
        have = ", ".join(f"{k:03d}" for k in pool) or "none"
        if number not in pool:
            raise ScenarioError(f"fold {number}: scenario '{self.name}' has no recording {number:03d} "
                                f"(it has: {have})")
        if len(pool) < 2:
            raise ScenarioError(f"fold {number}: scenario '{self.name}' has only recording {have}; "
                                "leave-one-recording-out needs two or more")
        return dataclasses.replace(self, train=tuple(k for k in pool if k != number), test=(number,))

    def shared(self, number: int) -> bool:
        """Whether track file ``number`` serves both splits (a dataset folder with a single recording)."""
        return number in self.train and number in self.test

    def start_window(self, tracks: Tracks, horizon_frames: int | None = None,
                     split: str | None = None) -> tuple[int, int]:
        """The frames an episode may start at in ``tracks``: inside :attr:`start_frames` and early enough that
        ``horizon_frames`` (default the time limit) still lie inside the recording.

        A recording that serves both splits is split in time: test episodes start in its last
        :data:`SHARED_TEST_SHARE` of frames, and training episodes end before that part begins, so no test episode
        replays traffic that training saw.

        :param split: ``"train"`` or ``"test"``: the split the episode is for (``None``: the whole recording).
        :raises ScenarioError: the recording (or its part for ``split``) is shorter than one episode.
        """
        horizon = int(round(self.time_limit_s / FRAME_S)) if horizon_frames is None else int(horizon_frames)
        lo, hi = tracks.first_frame, tracks.last_frame - horizon
        number = _TRACK_FILE.match(tracks.path.name) if tracks.path is not None else None
        split_in_time = split in ("train", "test") and number is not None and self.shared(int(number.group(1)))
        if split_in_time:
            cut = tracks.first_frame + int(round((1.0 - SHARED_TEST_SHARE) * (tracks.last_frame - tracks.first_frame)))
            lo, hi = (lo, min(hi, cut - horizon)) if split == "train" else (max(lo, cut), hi)
        if self.start_frames is not None:
            lo, hi = max(lo, self.start_frames[0]), min(hi, self.start_frames[1])
        if hi < lo:
            part = f" (its {split} part)" if split_in_time else ""
            raise ScenarioError(
                f"{tracks.path}: frames {tracks.first_frame}:{tracks.last_frame}{part} leave no start frame for an "
                f"episode of {horizon} frames in scenario '{self.name}'")
        return lo, hi


def _spec_stems(dataset: bool) -> list[str]:
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml")
                  if ("dataset_scenario" in read_toml(p, ScenarioError).get("scenario", {})) == dataset)


def bundled_names() -> list[str]:
    """Names of the scenario specs in ``scenarios/`` that ship with their map and recordings."""
    return _spec_stems(dataset=False)


def dataset_spec_names() -> list[str]:
    """Names of the scenario specs in ``scenarios/`` that name a scenario of a dataset folder."""
    return _spec_stems(dataset=True)


def read_spec_file(path: str | os.PathLike[str]) -> ScenarioSpec | DatasetScenarioSpec:
    """The checked ``[scenario]`` table of a spec TOML: a :class:`DatasetScenarioSpec` when it names
    ``dataset_scenario``, else a :class:`ScenarioSpec`.

    :raises ScenarioError: a missing or malformed file, key or value (the message names the file and the key).
    """
    p = Path(path)
    table = read_toml(p, ScenarioError).get("scenario")
    if isinstance(table, dict) and "dataset_scenario" not in table and "map" not in table:
        raise ScenarioError(f"{p}: scenario.map: missing required key (or scenario.dataset_scenario, "
                            "a scenario of --dataset-dir)")
    cls = DatasetScenarioSpec if isinstance(table, dict) and "dataset_scenario" in table else ScenarioSpec
    spec = load_spec(cls, p, table="scenario", error=ScenarioError)
    if spec.name != p.stem:
        raise ScenarioError(f"{p}: scenario.name: '{spec.name}' differs from the file name '{p.stem}'")
    return spec


def load_spec_file(path: str | os.PathLike[str], dataset_dir: str | os.PathLike[str] | None = None) -> Scenario:
    """A scenario from a spec TOML (paths in it relative to the file; a ``dataset_scenario`` in ``dataset_dir``).

    :raises ScenarioError: a malformed spec, a dataset spec without ``dataset_dir``, or one whose scenario or
        recordings the folder does not have.
    """
    p = Path(path)
    spec = read_spec_file(p)
    if isinstance(spec, ScenarioSpec):
        base = p.resolve().parent
        return Scenario(spec.name, (base / spec.map).resolve(), (base / spec.recordings).resolve(), spec.train,
                        spec.test, spec.start_frames, spec.time_limit_s, p, spec.recording)
    if dataset_dir is None:
        raise ScenarioError(f"{p}: scenario '{spec.name}' is scenario '{spec.dataset_scenario}' of an INTERACTION "
                            "dataset folder; pass --dataset-dir")
    found = from_dataset(_dataset_root(dataset_dir), spec.dataset_scenario, spec.time_limit_s)
    have = found.available()
    for key in ("train", "test"):
        missing = [k for k in getattr(spec, key) or () if k not in have]
        if missing:
            listed = ", ".join(f"{k:03d}" for k in have) or "none"
            raise ScenarioError(f"{p}: scenario.{key}: no recording {missing[0]:03d} in {found.recordings_dir} "
                                f"(it has: {listed})")
    train, test = spec.train, spec.test
    if test is None and train is not None:
        test = tuple(k for k in have if k not in train)
    elif train is None and test is not None:
        train = tuple(k for k in have if k not in test)
    elif train is None:
        train, test = found.train, found.test
    if have and (not train or not test):  # a folder without recordings fails when they are asked for
        which = "train" if not train else "test"
        raise ScenarioError(f"{p}: scenario.{which}: no recording of {found.recordings_dir} is left for it")
    return dataclasses.replace(found, name=spec.name, train=train, test=test, start_frames=spec.start_frames,
                               spec_path=p)


def _dataset_root(dataset_dir: str | os.PathLike[str]) -> Path:
    root = Path(dataset_dir)
    if not root.is_dir():
        raise ScenarioError(f"{root}: dataset folder not found")
    return root


def dataset_scenarios(dataset_dir: str | os.PathLike[str]) -> list[str]:
    """Scenario names (map stems) of an INTERACTION dataset folder."""
    maps = Path(dataset_dir) / "maps"
    return sorted(p.stem for p in maps.glob("*.osm")) if maps.is_dir() else []


def from_dataset(dataset_dir: str | os.PathLike[str], name: str, time_limit_s: float = 50.0) -> Scenario:
    """A scenario of an INTERACTION dataset folder in the official layout.

    :raises ScenarioError: the folder has no ``maps/<name>.osm``.
    """
    root = Path(dataset_dir)
    osm = root / "maps" / f"{name}.osm"
    if not osm.is_file():
        if osm.exists():  # there, but a folder or not a regular file: said as such, not as an unknown scenario
            check_input(osm, ScenarioError, "map file")
        have = ", ".join(dataset_scenarios(root)) or "none"
        raise ScenarioError(f"{root}: unknown scenario '{name}' (no maps/{name}.osm; maps there: {have})")
    rec = root / "recorded_trackfiles" / name
    probe = Scenario(name, osm, rec, (), (), None, time_limit_s)
    numbers = probe.available()
    n_test = max(1, math.ceil(len(numbers) / 5)) if numbers else 0
    test = numbers[len(numbers) - n_test:]
    train = numbers[: len(numbers) - n_test] or test
    return Scenario(name, osm, rec, train, test, None, time_limit_s)


def load_scenario(name: str | os.PathLike[str], dataset_dir: str | os.PathLike[str] | None = None) -> Scenario:
    """Resolve a scenario by name: a spec file path, a scenario of ``dataset_dir``, or a bundled spec.

    :param name: ``intersection`` / ``roundabout`` (bundled), a map stem of ``dataset_dir``, a spec of a dataset
        scenario (``sr_paper``, ``va_paper``; with ``dataset_dir``), or a ``.toml`` path.
    :param dataset_dir: an INTERACTION dataset folder (official layout), or ``None``.
    :raises ScenarioError: an unknown scenario (the message lists the known ones) or a malformed spec.
    """
    text = str(name)
    if text.endswith(".toml"):
        return load_spec_file(text, dataset_dir)
    if dataset_dir is not None:
        root = _dataset_root(dataset_dir)
        specs = bundled_names() + dataset_spec_names()
        if (root / "maps" / f"{text}.osm").is_file() or text not in specs:
            return from_dataset(root, text)
    spec = SCENARIOS_DIR / f"{text}.toml"
    if not spec.is_file():
        raise ScenarioError(
            f"unknown scenario '{text}' (bundled: {', '.join(bundled_names()) or 'none'}; "
            "for an INTERACTION scenario pass --dataset-dir)")
    return load_spec_file(spec, dataset_dir)
