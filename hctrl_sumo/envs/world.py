"""What stays fixed for a scenario: its map, task routes, SUMO network, highway-env road, controller bank and
SUMO session, and what is read once per recording (its tracks, entry speeds, matched routes, track births)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hctrl_sumo.dataset.scenario import Scenario, load_scenario
from hctrl_sumo.dataset.tracks import Tracks, load_tracks
from hctrl_sumo.envs.road import road_network_from_net
from hctrl_sumo.maps.lanelet_map import load_map
from hctrl_sumo.maps.routes import TaskRoute, task_routes
from hctrl_sumo.planning.bank import ControllerBank, load_bank
from hctrl_sumo.planning.scene import ReferencePath
from hctrl_sumo.sim.matching import LaneIndex
from hctrl_sumo.sim.network import NetworkFiles, network_for
from hctrl_sumo.sim.reactive import MatchedRoute, match_tracks
from hctrl_sumo.sim.session import SumoSession

ENTRY_RADIUS_M = 15.0
"""A recorded track whose first pose is this close to a route's entry (and heads its way) entered on it."""
ENTRY_HEADING_DEG = 30.0


def route_edges(route: TaskRoute, lanelet_lanes: dict[int, list[str]]) -> list[str]:
    """The SUMO edges a task route runs on, in order (junction-internal lanes left out).

    :param route: a task route of the map.
    :param lanelet_lanes: lanelet id -> the SUMO lanes converted from it.
    """
    edges: list[str] = []
    for lid in route.lanelet_ids:
        for lane in lanelet_lanes.get(int(lid), []):
            if lane.startswith(":"):
                continue
            edge = lane.rsplit("_", 1)[0]
            if not edges or edges[-1] != edge:
                edges.append(edge)
    return edges


@dataclass
class World:
    """A scenario's fixed parts and its per-recording caches; :func:`load_world` builds one.

    :param key: what the world was built from (a different key needs another world).
    :param name: the scenario as the config names it.
    """

    key: tuple[Any, ...]
    name: str
    scenario: Scenario
    routes: list[TaskRoute]
    paths: list[ReferencePath]
    route_edges: list[list[str]]
    network: NetworkFiles
    road_network: Any
    bank: ControllerBank
    session: SumoSession
    _tracks: dict[Path, Tracks] = field(default_factory=dict)
    _entry_speeds: dict[tuple[Path, int], float] = field(default_factory=dict)
    _matched: dict[Path, dict[int, MatchedRoute | None]] = field(default_factory=dict)
    _births: dict[Path, dict[int, np.ndarray]] = field(default_factory=dict)
    _index: LaneIndex | None = None

    def tracks(self, path: Path) -> Tracks:
        """The recording at ``path`` (read once)."""
        if path not in self._tracks:
            self._tracks[path] = load_tracks(path, self.network.extent())
        return self._tracks[path]

    def lane_index(self) -> LaneIndex:
        """The network's lane index (built on first use: only reactive traffic and followers need it)."""
        if self._index is None:
            self._index = LaneIndex.from_file(self.network.net)
        return self._index

    def matched_routes(self, path: Path) -> dict[int, MatchedRoute | None]:
        """Track id -> its route matched on the network, for the recording at ``path`` (matched once)."""
        if path not in self._matched:
            self._matched[path] = match_tracks(self.lane_index(), self.tracks(path))
        return self._matched[path]

    def entry_speed(self, path: Path, route: TaskRoute, default: float) -> float:
        """The median first speed of the recorded vehicles entering on ``route``'s entry, or ``default`` (m/s).

        :param path: the recording.
        :param route: the ego's task route.
        :param default: the speed where no recorded vehicle entered there.
        """
        key = (path, route.entry_id)
        if key not in self._entry_speeds:
            tracks = self.tracks(path)
            pose = route.point_at(0.0)
            # first row of every track, and whether it starts near the entry heading the route's way
            starts = np.flatnonzero(np.r_[True, np.diff(tracks.track_id) != 0])
            near = (np.hypot(tracks.x[starts] - pose[0], tracks.y[starts] - pose[1]) < ENTRY_RADIUS_M) & (
                np.cos(tracks.psi_rad[starts] - pose[2]) > math.cos(math.radians(ENTRY_HEADING_DEG)))
            speeds = np.hypot(tracks.vx[starts[near]], tracks.vy[starts[near]])
            self._entry_speeds[key] = float(np.median(speeds)) if speeds.size else float(default)
        return self._entry_speeds[key]

    def births(self, path: Path) -> dict[int, np.ndarray]:
        """Frame -> rows of the recording at ``path`` where a track begins."""
        if path not in self._births:
            tracks = self.tracks(path)
            first = np.ones(len(tracks.track_id), dtype=bool)
            first[1:] = tracks.track_id[1:] != tracks.track_id[:-1]  # rows are sorted by (track_id, frame_id)
            rows = np.flatnonzero(first)
            frames = tracks.frame_id[rows]
            self._births[path] = {int(f): rows[frames == f] for f in np.unique(frames)}
        return self._births[path]

    def close(self) -> None:
        """Close the SUMO session."""
        self.session.close()


def world_key(scenario: str, dataset_dir: str | Path | None, fold: int | None,
              controllers: str | Path) -> tuple[Any, ...]:
    """What a world is built from: another key needs another world (:func:`load_world`'s arguments)."""
    return (scenario, str(dataset_dir), fold, str(controllers))


def load_world(scenario: str, dataset_dir: str | Path | None, fold: int | None, controllers: str | Path,
               step_length: float) -> World:
    """Load a scenario's map, routes, network and controller bank, and make its SUMO session (not started; each
    episode sets its ``--seed`` and starts it).

    :param scenario: a bundled scenario name or one of ``dataset_dir``.
    :param dataset_dir: an INTERACTION folder, or None for the bundled data.
    :param fold: None, or leave-one-recording-out: this track-file number is the test split, the others train.
    :param controllers: a controller-bank spec (path or bundled name).
    :param step_length: SUMO's step (s).
    """
    spec = load_scenario(scenario, dataset_dir)
    if fold is not None:
        spec = spec.fold(fold)
    routes = task_routes(load_map(spec.map_path))
    network = network_for(spec.map_path)
    lanes = network.lanelet_lanes()
    bank = load_bank(controllers)
    session = SumoSession(network.net, step_length=step_length)
    return World(
        key=world_key(scenario, dataset_dir, fold, controllers), name=scenario, scenario=spec, routes=routes,
        paths=[ReferencePath(r.centerline, r.s) for r in routes], route_edges=[route_edges(r, lanes) for r in routes],
        network=network, road_network=road_network_from_net(network.net), bank=bank, session=session,
    )
