"""hctrl replay: a recording in SUMO, its fidelity and speed."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import add_command, frames_arg, json_arg, print_json, seed_arg


def _cmd_replay(args: argparse.Namespace) -> int:
    from hctrl_sumo.sim.runner import run_recording

    report = run_recording(args.scenario, args.track_file, dataset_dir=args.dataset_dir, agents=args.agents,
                           frames=args.frames, seed=args.seed).as_dict()
    if args.json:
        print_json(report)
        return 0
    routes = report.pop("routes", {})
    for key, value in report.items():
        sys.stdout.write(f"{key}: {value}\n")
    for name, r in routes.items():
        q = r["travel_time_ratio"]
        sys.stdout.write(f"route {name}: {r['vehicles']} vehicles, {r['arrived_on_time']} on time, travel-time "
                         f"ratio median {q['median']} (p10 {q['p10']}, p90 {q['p90']})\n")
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "replay", "Run a recording in SUMO and measure its fidelity and speed.\n"
                            "Replayed with moveToXY, or driven by SUMO's own drivers (--agents reactive).",
             "hctrl replay --scenario roundabout --track-file 0 --frames 1:300 --json")
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--track-file", required=True, help="track-file number K (vehicle_tracks_K.csv) or file name")
    p.add_argument("--agents", choices=("replay", "reactive"), default="replay",
                   help="replay: moveToXY every step (default); reactive: SUMO's drivers drive the demand")
    p.add_argument("--frames", type=frames_arg, help="inclusive frame window A:B (default the whole recording)")
    p.add_argument("--seed", type=seed_arg, default=0, help="SUMO seed (default 0)")
    json_arg(p, "the measurements as one JSON object")
    p.set_defaults(func=_cmd_replay)
