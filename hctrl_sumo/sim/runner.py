"""Run one recording of a scenario in SUMO, replayed or SUMO-driven: the stage behind ``hctrl replay``.

:func:`run_reactive` lets SUMO's drivers drive a recording's demand (:class:`~hctrl_sumo.sim.reactive.ReactiveTraffic`)
and measures it against the recording: arrivals, travel times, collisions, teleports and, given the map, how many
vehicles come to a stop at its stop lines in the recording and in SUMO (:mod:`hctrl_sumo.sim.stop_lines`).
"""

from __future__ import annotations

import os
import time

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import FRAME_S, Tracks, load_tracks
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.reactive import ReactiveTraffic, lane_index_for
from hctrl_sumo.sim.replay import RunReport, bare_steps_per_s, check_frames, run_replay, simulator_fault, vehicle_id
from hctrl_sumo.sim.session import SumoSession, sumo_errors
from hctrl_sumo.sim.stop_lines import StopLineWatch, recorded_stops, stop_lines, stop_shares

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
    return run_reactive(net.net, tracks, frames, seed, stop_line_map=sc.map_path)


def run_reactive(net_file: str | os.PathLike[str], tracks: Tracks, frames: tuple[int, int] | None = None,
                 seed: int = 0, *, stop_line_map: str | os.PathLike[str] | None = None) -> RunReport:
    """Run the recorded demand with SUMO's drivers over ``frames`` (then on until every inserted vehicle has
    arrived or passed its deadline) and report collisions, how many arrived within twice their recorded time and
    how SUMO's travel times compare with the recorded ones, overall and per route (:meth:`ReactiveTraffic.trips`).

    :param stop_line_map: the network's Lanelet2 map: also report, overall and per route, the share of the
        vehicles that came to a stop at one of its stop lines in the recording and in SUMO
        (``stop_line_stop_share``, :mod:`hctrl_sumo.sim.stop_lines`).
    :raises SimulatorFault: SUMO refused or failed on the valid input (one line: vehicle, recording, frame).
    """
    a, b = check_frames(tracks, frames)
    watch = None if stop_line_map is None else StopLineWatch(stop_lines(stop_line_map))
    index = lane_index_for(net_file)
    pairs: set[frozenset[str]] = set()
    teleports = 0
    with SumoSession(net_file, seed=seed, begin=(a - 1) * FRAME_S) as sim:
        traffic = ReactiveTraffic(sim, tracks, index, start_frame=a)
        frame = a
        t0 = time.perf_counter()
        try:
            while True:
                if frame <= b:
                    traffic.apply(frame)
                else:
                    traffic.release_holds(frame)
                sim.step()
                traffic.observe()
                if watch is not None:
                    ids = [v for v in sim.vehicle_ids() if v in traffic.inserted]
                    watch.observe(ids, sim.poses(ids))
                pairs.update(frozenset((c.collider, c.victim)) for c in sim.collisions())
                teleports += len(sim.teleported_ids())
                if frame >= b:
                    waiting = [v for v in traffic.inserted if v not in traffic.arrived_at]
                    if not waiting or sim.time > max(traffic.deadline(v) for v in waiting):
                        break
                frame += 1
        except sumo_errors() as exc:
            raise simulator_fault(tracks, frame, exc) from None
        steps = frame - a + 1
        elapsed = time.perf_counter() - t0
    trips = traffic.trips()
    routes = trips.pop("routes")
    trips.pop("vehicles")
    if watch is not None:
        recorded = {vehicle_id(t) for t in recorded_stops(tracks, watch.segments, (a, b))}
        groups: dict[str, list[str]] = {}
        for vid in traffic.inserted:
            groups.setdefault(traffic.route_name(vid), []).append(vid)
        shares = stop_shares({"": list(traffic.inserted), **groups}, recorded, watch.stopped)
        trips["stop_line_stop_share"] = shares.pop("")
        for name, share in shares.items():
            routes[name]["stop_line_stop_share"] = share
    return RunReport(
        "reactive", steps, len(traffic.inserted), {"median": None, "max": None}, 0, len(pairs),
        steps / max(elapsed, 1e-9), bare_steps_per_s(str(net_file), steps, seed),
        {**trips, "unmatched_tracks": len(traffic.unmatched), "teleports": teleports, "routes": routes},
    )
