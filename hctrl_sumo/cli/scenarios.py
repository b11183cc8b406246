"""hctrl scenarios generate|record: stand-alone SUMO scenarios of a recording, and the bundled recordings."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import Parser, add_command, json_arg, print_json, seed_arg


def _cmd_scenarios_generate(args: argparse.Namespace) -> int:
    from hctrl_sumo.fileio import check_folder
    from hctrl_sumo.sim.generate import generate_scenario

    check_folder(args.out)  # before the recording is matched to routes
    g = generate_scenario(args.scenario, args.out, dataset_dir=args.dataset_dir, track_file=args.track_file,
                          seed=args.seed)
    if args.json:
        print_json({"net": str(g.net), "routes": str(g.routes), "config": str(g.config), "vehicles": g.vehicles,
                     "unmatched": g.unmatched, "begin_s": g.begin_s, "end_s": g.end_s})
        return 0
    sys.stdout.write(f"{g.config}: {g.vehicles} vehicles ({g.unmatched} tracks unmatched), "
                     f"{g.begin_s:.1f}-{g.end_s:.1f} s; run: sumo -c {g.config}\n")
    return 0


def _cmd_scenarios_record(args: argparse.Namespace) -> int:
    from hctrl_sumo.sim.record import record_scenario

    summary = record_scenario(args.scenario, seed=args.seed, count=args.count, duration_s=args.duration,
                              out_dir=args.out, progress=not args.json)
    if args.json:
        print_json(summary)
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "scenarios", "Stand-alone SUMO scenarios of a recording, and the bundled recordings.",
             "hctrl scenarios generate --scenario roundabout --out gen/")
    ssub = p.add_subparsers(dest="scenarios_command", required=True, parser_class=Parser)
    q = add_command(ssub, "generate", "Write a stand-alone SUMO scenario of a recording: network, routes and .sumocfg.\n"
                               "sumo and sumo-gui open NAME.sumocfg as they are; it holds the options the "
                               "project's simulations run with.",
             "hctrl scenarios generate --scenario roundabout --out gen/ && sumo-gui -c gen/roundabout.sumocfg")
    q.add_argument("--scenario", required=True, help="bundled scenario or one of --dataset-dir")
    q.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    q.add_argument("--track-file", help="track-file number or name (default the scenario's first)")
    q.add_argument("--seed", type=seed_arg, default=0, help="SUMO seed written into the configuration (default 0)")
    q.add_argument("--out", required=True, help="output folder")
    json_arg(q, "the written files and what they hold as one JSON object")
    q.set_defaults(func=_cmd_scenarios_generate)
    q = add_command(ssub, "record", "Record SUMO's default drivers on a bundled map in the INTERACTION track format.\n"
                             "This remakes the bundled recordings.", "hctrl scenarios record --scenario roundabout")
    q.add_argument("--scenario", required=True, help="bundled scenario (its spec's [scenario.recording] gives defaults)")
    q.add_argument("--seed", type=seed_arg, help="seed of vehicle_tracks_000 (file k gets seed + k)")
    q.add_argument("--count", type=int, help="number of recordings")
    q.add_argument("--duration", type=float, help="recorded seconds per file")
    q.add_argument("--out", help="output folder (default the scenario's recordings folder)")
    json_arg(q, "the summary as one JSON object")
    q.set_defaults(func=_cmd_scenarios_record)
