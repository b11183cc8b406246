"""Stand-alone SUMO scenarios from a recording: network, routes of the recorded vehicles, and a ``.sumocfg``.

:func:`generate_scenario` writes ``NAME.net.xml`` (the converted map), ``NAME.rou.xml`` (one ``<vehicle>`` per
recorded track, departing at its recorded time, lane, position and speed on its matched route and arriving
where its recording ends, with its recorded length and width and its driver calibrated on its track,
:mod:`hctrl_sumo.sim.drivers`, held where it left the recorded area in a queue as reactive mode holds it) and
``NAME.sumocfg``, which ``sumo`` and ``sumo-gui`` open and run as they are. SUMO itself writes the
configuration from a :class:`SumoSession`'s command line, so it holds the options the project's simulations run
with (0.1 s steps, collision checks, no teleporting, ...). The simulation ends when every vehicle has had twice
its recorded travel time.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import FRAME_S, load_tracks
from hctrl_sumo.errors import SimulationError
from hctrl_sumo.fileio import atomic_copy, atomic_write_text, staging_dir
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.reactive import Departure, drivers_for, lane_index_for, plan_departures, routes_for
from hctrl_sumo.sim.replay import vehicle_id
from hctrl_sumo.sim.session import SumoSession


@dataclass(frozen=True)
class GeneratedScenario:
    """The files written and what they hold.

    :param vehicles: vehicles in the routes file. :param unmatched: tracks left out (no lane near them).
    :param begin_s: simulation begin (s). :param end_s: simulation end (s).
    """

    net: Path
    routes: Path
    config: Path
    vehicles: int
    unmatched: int
    begin_s: float
    end_s: float


def routes_xml(departures: list[Departure], prefix: str = "rec") -> str:
    """A SUMO routes file of ``departures``, sorted by departure time (SUMO requires it): one vType per vehicle
    with its size and, where it has one, its calibrated driver (desired speed, speed factor with no random
    deviation, acceleration and deceleration), and for a vehicle that left the recorded area in a queue a stop where
    it left, until the time it left (:data:`~hctrl_sumo.sim.reactive.QUEUED_EXIT_M_S`; SUMO halts one that gets
    there later for a moment, where reactive mode lifts the stop)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    for d in sorted(departures, key=lambda d: (d.frame, d.track_id)):
        vid = vehicle_id(d.track_id, prefix)
        drv = "" if d.driver is None else (
            f' maxSpeed="{d.driver.max_speed:.2f}" speedFactor="{d.driver.speed_factor:.3f}" speedDev="0"'
            f' accel="{d.driver.accel:.2f}" decel="{d.driver.decel:.2f}"')
        lines.append(f'    <vType id="{vid}_type" length="{d.length:.2f}" width="{d.width:.2f}"{drv}/>')
        lines.append(
            f'    <vehicle id="{vid}" type="{vid}_type" depart="{d.frame * FRAME_S:.1f}" departLane="{d.lane}" '
            f'departPos="{d.pos:.3f}" departSpeed="{d.speed:.3f}" arrivalPos="{d.arrival_pos:.3f}">')
        lines.append(f"        <route edges={quoteattr(' '.join(d.edges))}/>")
        if d.exit_s is not None:
            lines.append(f'        <stop lane={quoteattr(f"{d.edges[-1]}_{d.exit_lane}")} endPos="{d.exit_pos:.3f}" '
                         f'duration="0" until="{d.exit_s:.1f}"/>')
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def write_sumocfg(path: Path, net_name: str, routes_name: str, begin_s: float, end_s: float, seed: int = 0) -> None:
    """Have SUMO write ``path`` (``--save-configuration``) from the command line of a :class:`SumoSession` on
    these files, so that ``sumo -c`` and ``sumo-gui -c`` run with exactly the options the project's simulations
    run with. ``net_name`` and ``routes_name`` are files beside ``path``, named relative to it.

    :raises SimulationError: SUMO refused the command line.
    """
    session = SumoSession(net_name, seed=seed, route_files=[routes_name], begin=begin_s,
                          extra_args=["--end", repr(end_s)])
    cmd = [*session.command(), "--save-configuration", path.name, "--save-configuration.relative", "true"]
    run = subprocess.run(cmd, cwd=path.parent, capture_output=True, text=True, check=False)
    if run.returncode != 0 or not path.is_file():
        said = " ".join(line.strip() for line in (run.stderr + run.stdout).splitlines() if line.strip())
        raise SimulationError(f"{path}: SUMO could not write the configuration ({said[-300:]})")


def generate_scenario(
    scenario: str,
    out_dir: str | os.PathLike[str],
    *,
    dataset_dir: str | os.PathLike[str] | None = None,
    track_file: int | str | None = None,
    seed: int = 0,
) -> GeneratedScenario:
    """Write ``NAME.net.xml``, ``NAME.rou.xml`` and ``NAME.sumocfg`` for one recording of ``scenario``.

    :param scenario: a bundled scenario or one of ``dataset_dir`` (official layout).
    :param out_dir: output folder (files are staged and moved in only on success).
    :param track_file: the recording (number or file name; default the scenario's first one).
    :param seed: SUMO's seed written into the configuration (default 0).
    """
    sc = load_scenario(scenario, dataset_dir)
    if track_file is None:
        have = sc.available()
        track_file = have[0] if have else 0
    net = network_for(sc.map_path)
    tracks = load_tracks(sc.track_file(track_file), net.extent())
    index = lane_index_for(net.net)
    routes = routes_for(index, tracks)
    departures = [d for ds in plan_departures(tracks, index, routes, tracks.first_frame,
                                              drivers_for(index, tracks)).values() for d in ds]
    begin = (tracks.first_frame - 1) * FRAME_S
    end = max([d.frame * FRAME_S + 2.0 * d.travel_time_s for d in departures], default=tracks.last_frame * FRAME_S)
    end = max(end, tracks.last_frame * FRAME_S) + 1.0
    name = sc.name.lstrip(".") or "scenario"
    out = Path(out_dir)
    with staging_dir(out) as stage:
        atomic_copy(net.net, stage / f"{name}.net.xml")
        atomic_write_text(stage / f"{name}.rou.xml", routes_xml(departures))
        write_sumocfg(stage / f"{name}.sumocfg", f"{name}.net.xml", f"{name}.rou.xml", begin, end, seed)
    return GeneratedScenario(out / f"{name}.net.xml", out / f"{name}.rou.xml", out / f"{name}.sumocfg",
                             len(departures), sum(1 for r in routes.values() if r is None), begin, end)
