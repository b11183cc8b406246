"""hctrl render: a video of an episode, one frame per coordinator step."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import add_command, bank_arg, episode_args, print_json, with_bank


def _cmd_render(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.video import render_episode

    path, trace = render_episode(args.scenario, args.policy, args.seed, args.out, dataset_dir=args.dataset_dir,
                                 agents=args.agents, duration=args.duration, fps=args.fps,
                                 progress=not args.no_progress, env_config=with_bank(None, args.bank))
    if args.json:
        print_json({"path": str(path), "frames": len(trace.frames), "steps": trace.steps, "outcome": trace.outcome})
    else:
        sys.stdout.write(f"{path}: {len(trace.frames)} frames, {trace.steps} steps, {trace.outcome}\n")
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "render", "Render a video of an episode, one frame per coordinator step.\n"
                            "Each frame shows the time, speed, progress and the controller chosen.",
             "hctrl render --scenario roundabout --policy cilqr:3 --seed 0 --out episode.gif")
    episode_args(p)
    p.add_argument("--policy", required=True, help="hctrl:MODEL.zip, cilqr:K, fixed:NAME, random or sumo")
    bank_arg(p)
    p.add_argument("--fps", type=float, default=2.0, help="frames (coordinator steps) per second (default 2)")
    p.add_argument("--out", required=True, help="video file (.gif or .mp4)")
    p.set_defaults(func=_cmd_render)
