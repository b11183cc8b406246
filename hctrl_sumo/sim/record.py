"""Synthetic recordings: SUMO's default drivers on a network, recorded at 10 Hz in the INTERACTION format.

:func:`record_traffic` draws randomised demand on every route of the network (every entry edge at the
network's edge to every reachable exit edge), driver parameters (``sigma``, ``tau``, ``accel``, ``decel``,
``speedFactor``) and car sizes like real cars', lets SUMO drive them, and writes every vehicle's centre,
velocity, heading and size each 0.1 s with :class:`~hctrl_sumo.dataset.writer.TrackRecorder`. The same seed
gives the same file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hctrl_sumo.dataset.tracks import FRAME_S, Tracks
from hctrl_sumo.dataset.writer import TrackRecorder
from hctrl_sumo.sim.coords import front_to_centre, sumo_angle_to_psi
from hctrl_sumo.sim.session import SumoSession


@dataclass(frozen=True)
class DemandSpec:
    """How traffic is drawn for a recording (all ranges are uniform unless said otherwise).

    :param entry_flow_veh_h: range of the flow (veh/h) entering at each entry edge, drawn per entry.
    :param sigma: driver imperfection range (Krauss). :param tau: desired time headway range (s).
    :param accel: maximum acceleration range (m/s^2). :param decel: comfortable deceleration range (m/s^2).
    :param speed_factor: mean and standard deviation of the speed factor (clipped to 0.8..1.2).
    :param length_m: mean and standard deviation of car length (m), clipped to 3.5..5.6; ``van_share`` of the
        vehicles are vans of length drawn in ``van_length_m``.
    :param warmup_s: seconds simulated before recording starts, so that the first frame is already busy.
    """

    entry_flow_veh_h: tuple[float, float] = (250.0, 550.0)
    sigma: tuple[float, float] = (0.2, 0.7)
    tau: tuple[float, float] = (0.8, 1.5)
    accel: tuple[float, float] = (1.8, 3.0)
    decel: tuple[float, float] = (3.5, 5.0)
    speed_factor: tuple[float, float] = (1.0, 0.08)
    length_m: tuple[float, float] = (4.5, 0.35)
    van_share: float = 0.06
    van_length_m: tuple[float, float] = (5.2, 6.2)
    warmup_s: float = 60.0


@dataclass(frozen=True)
class Route:
    """A route of the network: an edge sequence from an entry edge to an exit edge."""

    route_id: str
    edges: tuple[str, ...]


@dataclass
class RecordingResult:
    """What :func:`record_traffic` produced.

    :param tracks: the recording. :param vehicles_in_junction: vehicles inside the junction area at each frame.
    """

    tracks: Tracks
    vehicles_in_junction: np.ndarray
    routes: list[Route] = field(default_factory=list)


def network_routes(net_file: str | os.PathLike[str], vclass: str = "passenger") -> list[Route]:
    """Every shortest route from each entry edge (no incoming edge) to each reachable exit edge (no outgoing edge),
    leaving out U-turns back onto the same road."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    edges = [e for e in net.getEdges() if e.allows(vclass)]
    entries = [e for e in edges if not [i for i in e.getIncoming() if i.allows(vclass)]]
    exits = [e for e in edges if not [o for o in e.getOutgoing() if o.allows(vclass)]]
    routes: list[Route] = []
    for a in sorted(entries, key=lambda e: e.getID()):
        for b in sorted(exits, key=lambda e: e.getID()):
            if a.getFromNode() == b.getToNode():
                continue
            path, _ = net.getShortestPath(a, b, vClass=vclass)
            if path:
                routes.append(Route(f"r{len(routes)}", tuple(e.getID() for e in path)))
    return routes


def junction_centres(net_file: str | os.PathLike[str], min_edges: int = 3) -> np.ndarray:
    """Positions (n, 2) of the network's real junctions (nodes where at least ``min_edges`` edges meet)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    pts = [n.getCoord()[:2] for n in net.getNodes()
           if len(n.getIncoming()) + len(n.getOutgoing()) >= min_edges and n.getType() != "dead_end"]
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def in_junction_area(x: np.ndarray, y: np.ndarray, centres: np.ndarray, radius_m: float = 20.0) -> np.ndarray:
    """Whether each point (x, y) lies within ``radius_m`` of a junction centre."""
    if centres.size == 0:
        return np.zeros(np.shape(x), dtype=bool)
    d2 = (np.asarray(x)[:, None] - centres[None, :, 0]) ** 2 + (np.asarray(y)[:, None] - centres[None, :, 1]) ** 2
    return np.any(d2 <= radius_m**2, axis=1)


def _draw_sizes(rng: np.random.Generator, spec: DemandSpec) -> tuple[float, float]:
    if rng.random() < spec.van_share:
        length = float(rng.uniform(*spec.van_length_m))
    else:
        length = float(np.clip(rng.normal(*spec.length_m), 3.5, 5.6))
    # Width grows with length as in real fleets (about 1.7 m for a small car, 2.0 m for a van).
    width = float(np.clip(1.80 + 0.12 * (length - 4.5) + rng.normal(0.0, 0.05), 1.6, 2.2))
    return round(length, 2), round(width, 2)


def map_speeds(net_file: str | os.PathLike[str]) -> dict[str, float]:
    """The map's speed limit of every lane of a converted network, internal lanes included, ignoring the curve
    speeds (:mod:`hctrl_sumo.maps.curve_speed`): each edge's speed in the plain ``<stem>.edg.xml`` beside the
    network, and for an internal lane the mean of its two edges' (netconvert's own rule).

    :raises FileNotFoundError: no plain edge file beside the network.
    """
    import xml.etree.ElementTree as ET

    import sumolib

    net_path = Path(net_file)
    plain = net_path.with_name(net_path.name.removesuffix(".net.xml") + ".edg.xml")
    # netconvert writes speeds to 0.01 m/s
    limit = {e.get("id"): round(float(e.get("speed")), 2) for e in ET.parse(plain).getroot().iter("edge")}
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    out: dict[str, float] = {}
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            out[lane.getID()] = limit[edge.getID()]
            for con in lane.getOutgoing():
                if con.getViaLaneID():
                    out[con.getViaLaneID()] = round(0.5 * (limit[edge.getID()] + limit[con.getTo().getID()]), 2)
    return out


def record_traffic(
    net_file: str | os.PathLike[str],
    out_csv: str | os.PathLike[str],
    *,
    seed: int,
    duration_s: float,
    spec: DemandSpec = DemandSpec(),
    routes: list[Route] | None = None,
    junction_radius_m: float = 20.0,
    lane_speeds: str = "curve",
) -> RecordingResult:
    """Drive SUMO's default drivers on ``net_file`` with random demand and write the recording to ``out_csv``.

    :param seed: seeds both the demand draw (numpy Generator) and SUMO.
    :param duration_s: recorded seconds (frames 1 .. duration_s * 10), after ``spec.warmup_s`` of warm-up.
    :param routes: the routes to load with traffic (default :func:`network_routes`).
    :param junction_radius_m: radius around each junction centre counted as the junction area (m).
    :param lane_speeds: ``"curve"`` (the network's lane speeds, default) or ``"map"`` (the map's limits on every
        lane, curves included: :func:`map_speeds`).
    """
    rng = np.random.default_rng(seed)
    routes = routes if routes is not None else network_routes(net_file)
    if not routes:
        raise ValueError(f"{net_file}: no route from an entry edge to an exit edge")
    total_s = spec.warmup_s + duration_s
    # Poisson arrivals per route: each entry's flow is drawn, then split over its routes with random weights.
    by_entry: dict[str, list[Route]] = {}
    for r in routes:
        by_entry.setdefault(r.edges[0], []).append(r)
    departures: list[tuple[float, Route]] = []
    for entry in sorted(by_entry):
        rs = by_entry[entry]
        flow = rng.uniform(*spec.entry_flow_veh_h) / 3600.0
        weights = rng.dirichlet(np.ones(len(rs)))
        for r, w in zip(rs, weights):
            t = rng.exponential(1.0 / (flow * w))
            while t < total_s:
                departures.append((round(t, 1), r))
                t += rng.exponential(1.0 / (flow * w))
    departures.sort(key=lambda d: (d[0], d[1].route_id))
    centres = junction_centres(net_file)
    recorder = TrackRecorder()
    size: dict[str, tuple[float, float]] = {}
    track_of: dict[str, int] = {}
    in_junction: list[int] = []
    n_frames = int(round(duration_s / FRAME_S))
    warm_steps = int(round(spec.warmup_s / FRAME_S))
    with SumoSession(net_file, seed=seed) as sim:
        if lane_speeds == "map":
            for lane, speed in map_speeds(net_file).items():
                sim.api.lane.setMaxSpeed(lane, speed)
        for r in routes:
            sim.add_route(r.route_id, r.edges)
        for k, (t, r) in enumerate(departures):
            length, width = _draw_sizes(rng, spec)
            vid = f"v{k}"
            size[vid] = (length, width)
            sim.add_vehicle(
                vid, r.route_id, depart=t, depart_lane="best", depart_speed="max", length=length, width=width,
                driver={
                    "sigma": rng.uniform(*spec.sigma), "tau": rng.uniform(*spec.tau), "accel": rng.uniform(*spec.accel),
                    "decel": rng.uniform(*spec.decel),
                    "speedFactor": float(np.clip(rng.normal(*spec.speed_factor), 0.8, 1.2)),
                },
            )
        for _ in range(warm_steps):
            sim.step()
        for frame in range(1, n_frames + 1):
            sim.step()
            ids = sim.vehicle_ids()
            if not ids:
                in_junction.append(0)
                continue
            pose = sim.poses(ids)
            lengths = np.array([size[v][0] for v in ids])
            xc, yc = front_to_centre(pose[:, 0], pose[:, 1], pose[:, 2], lengths)
            psi = sumo_angle_to_psi(pose[:, 2])
            in_junction.append(int(in_junction_area(xc, yc, centres, junction_radius_m).sum()))
            for i, vid in enumerate(ids):
                tid = track_of.setdefault(vid, len(track_of) + 1)
                v = float(pose[i, 3])
                recorder.add(tid, frame, float(xc[i]), float(yc[i]), v * float(np.cos(psi[i])), v * float(np.sin(psi[i])),
                             float(psi[i]), size[vid][0], size[vid][1])
    tracks = recorder.write(Path(out_csv))
    return RecordingResult(tracks, np.array(in_junction), routes)


def record_scenario(
    scenario: str,
    *,
    seed: int | None = None,
    count: int | None = None,
    duration_s: float | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    progress: bool = False,
) -> dict[str, object]:
    """Make a bundled scenario's recordings: ``vehicle_tracks_000 .. count-1`` with seeds ``seed .. seed+count-1``.

    Defaults come from the spec's ``[scenario.recording]`` table, so that ``hctrl scenarios record --scenario
    NAME`` reproduces the shipped files. Also writes ``recordings.json`` beside them with the figures (tracks,
    frames, size, vehicles in the junction area per frame) and the command.

    :param scenario: a bundled scenario name or spec path.
    :param out_dir: output folder (default the scenario's recordings folder).
    :returns: the summary written to ``recordings.json``.
    """
    from hctrl_sumo.dataset.scenario import RecordingSpec, load_scenario, track_file_name
    from hctrl_sumo.errors import ScenarioError
    from hctrl_sumo.fileio import atomic_write_json, check_folder, json_text
    from hctrl_sumo.sim.network import network_for

    sc = load_scenario(scenario)
    rec = sc.recording or RecordingSpec()
    if sc.spec_path is None:
        raise ScenarioError(f"scenario '{sc.name}' is a dataset scenario: only bundled scenarios are recorded")
    seed = rec.seed if seed is None else int(seed)
    count = rec.count if count is None else int(count)
    duration_s = rec.duration_s if duration_s is None else float(duration_s)
    if count < 1 or not 0 < duration_s < float("inf"):  # NaN too; inf would record for ever
        raise ScenarioError(f"scenario '{sc.name}': count must be >= 1 and duration a finite number > 0 s, "
                            f"got {count} and {duration_s}")
    out = check_folder(out_dir if out_dir is not None else sc.recordings_dir)
    net = network_for(sc.map_path)
    demand = DemandSpec(entry_flow_veh_h=rec.entry_flow_veh_h, warmup_s=rec.warmup_s)
    files = []
    for k in range(count):
        path = out / track_file_name(k)
        res = record_traffic(net.net, path, seed=seed + k, duration_s=duration_s, spec=demand,
                             lane_speeds=rec.lane_speeds)
        j = res.vehicles_in_junction
        files.append({
            "file": path.name, "seed": seed + k, "tracks": int(res.tracks.track_ids.shape[0]),
            "frames": int(res.tracks.last_frame - res.tracks.first_frame + 1), "bytes": path.stat().st_size,
            "vehicles_per_frame_mean": round(len(res.tracks) / max(j.shape[0], 1), 2),
            "vehicles_in_junction_area_per_frame": {"mean": round(float(j.mean()), 2), "median": float(np.median(j)),
                                                     "share_of_frames_with_any": round(float((j > 0).mean()), 3)},
        })
        if progress:
            print(json_text(files[-1]), flush=True)
    command = f"hctrl scenarios record --scenario {sc.name} --seed {seed} --count {count} --duration {duration_s:g}"
    summary: dict[str, object] = {
        "scenario": sc.name, "command": command, "duration_s": duration_s, "warmup_s": rec.warmup_s,
        "entry_flow_veh_h": list(rec.entry_flow_veh_h), "lane_speeds": rec.lane_speeds, "changes": list(rec.changes),
        "junction_area": "within 20 m of a junction node where 3 or more edges meet", "recordings": files,
        "total_bytes": sum(int(f["bytes"]) for f in files),
    }
    atomic_write_json(out / "recordings.json", summary)
    return summary
