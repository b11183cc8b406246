"""Run one recording of a scenario in SUMO, replayed or SUMO-driven: the stage behind ``hctrl replay``."""

from __future__ import annotations

import os

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.reactive import run_reactive
from hctrl_sumo.sim.replay import RunReport, run_replay

AGENTS = ("replay", "reactive")


def parse_frames(text: str) -> tuple[int, int]:
    """``"A:B"`` -> ``(A, B)``; raises ``ValueError`` on anything else."""
    a, sep, b = text.partition(":")
    if not sep or not a.strip().isdigit() or not b.strip().isdigit():
        raise ValueError(f"expected FIRST:LAST frame numbers, got {text!r}")
    return int(a), int(b)


def run_recording(
    scenario: str,
    track_file: int | str,
    *,
    dataset_dir: str | os.PathLike[str] | None = None,
    agents: str = "replay",
    frames: tuple[int, int] | None = None,
    seed: int = 0,
) -> RunReport:
    """Run track file ``track_file`` of ``scenario`` and measure it.

    :param scenario: a bundled scenario, a spec path, or a scenario of ``dataset_dir`` (official layout).
    :param track_file: the track-file number (``3``, ``"003"``) or name (``vehicle_tracks_003.csv``).
    :param agents: ``"replay"`` (moveToXY every step, default; a ``pedestrian_tracks_NNN.csv`` beside the
        track file is replayed too) or ``"reactive"`` (SUMO drives the vehicle demand).
    :param frames: inclusive frame window (default the whole recording).
    :param seed: SUMO's seed (default 0).
    :raises ScenarioError, TrackFileError, MapError, SimulationError: bad input, one line each.
    """
    if agents not in AGENTS:
        raise SimulationError(f"unknown agents '{agents}' (expected {' or '.join(AGENTS)})")
    sc = load_scenario(scenario, dataset_dir)
    path = sc.track_file(track_file)
    net = network_for(sc.map_path)
    tracks = load_tracks(path, net.extent())
    ped_file = sc.pedestrian_file(int(path.stem.rsplit("_", 1)[1]))
    if agents == "replay":
        peds = None if ped_file is None else load_tracks(ped_file, net.extent())
        return run_replay(str(net.net), tracks, frames, seed, peds)
    return run_reactive(net.net, tracks, frames, seed)
