"""Replay speed: SUMO steps per second with the recorded vehicles placed by moveToXY every step, beside SUMO
stepping the same network the same number of times with no vehicles moved (measured in the same run), and
SUMO driving the same demand itself (reactive mode).

    python bench/replay.py [--scenario roundabout] [--track-file 0] [--dataset-dir D] [--json]

The last line printed is one JSON object: ``replay_steps_per_s``, ``bare_sumo_steps_per_s``,
``ratio_replay_vs_bare``, ``reactive_steps_per_s``, ``ratio_reactive_vs_bare``, ``vehicles_per_frame``.
"""

from __future__ import annotations

import argparse
import sys

from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.dataset.tracks import load_tracks
from hctrl_sumo.fileio import json_text
from hctrl_sumo.sim.network import network_for
from hctrl_sumo.sim.reactive import lane_index_for
from hctrl_sumo.sim.replay import run_replay
from hctrl_sumo.sim.runner import run_reactive


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="roundabout")
    ap.add_argument("--track-file", default="0")
    ap.add_argument("--dataset-dir")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each; the best is reported (default 3)")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario, args.dataset_dir)
    files = network_for(sc.map_path)
    tracks = load_tracks(sc.track_file(args.track_file), files.extent())
    net = files.net
    lane_index_for(net)  # map matching is set-up, not stepping: build the index before timing
    replay = [run_replay(str(net), tracks) for _ in range(args.repeat)]
    reactive = [run_reactive(net, tracks) for _ in range(args.repeat)]
    best = max(replay, key=lambda r: r.sim_steps_per_s)
    bare = max(r.bare_sumo_steps_per_s for r in replay)
    react = max(r.sim_steps_per_s for r in reactive)
    out = {
        "scenario": sc.name, "track_file": sc.track_file(args.track_file).name, "frames": best.frames,
        "vehicles_per_frame": round(len(tracks) / best.frames, 2),
        "replay_steps_per_s": round(best.sim_steps_per_s, 1), "bare_sumo_steps_per_s": round(bare, 1),
        "ratio_replay_vs_bare": round(best.sim_steps_per_s / bare, 5),
        "reactive_steps_per_s": round(react, 1), "ratio_reactive_vs_bare": round(react / bare, 5),
        "replay_position_error_m": best.position_error_m,
    }
    if not args.json:
        sys.stdout.write(
            f"{out['track_file']} of {sc.name}: replay {out['replay_steps_per_s']} steps/s, "
            f"reactive {out['reactive_steps_per_s']} steps/s, bare SUMO {out['bare_sumo_steps_per_s']} steps/s\n")
    sys.stdout.write(json_text(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
