"""hctrl demo: the main job, the shipped models against every baseline on the bundled scenarios."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import JOBS_HELP, add_command, bank_arg, jobs_arg, json_arg, print_json, seed_arg, with_bank


def _cmd_demo(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.demo import run_demo

    with_bank(None, args.bank)  # a malformed bank: one line, before any output
    summary = run_demo(args.out, episodes=args.episodes, seed=args.seed, progress=not args.no_progress,
                       jobs=args.jobs, bank=args.bank)
    sys.stderr.write(f"tables and figures in {args.out}/<scenario>/\n")
    if args.json:
        print_json(summary)
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "demo", "Run the main job: the shipped models against every baseline on the bundled scenarios.\n"
                          "Writes the results tables and figures of each scenario.", "hctrl demo --episodes 20 --out demo")
    p.add_argument("--out", default="demo", help="folder for <scenario>/results.* and figures (default demo/)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy and scenario (default 20)")
    p.add_argument("--seed", type=seed_arg, default=0, help="episode i is reset with seed + i (default 0)")
    p.add_argument("--jobs", type=jobs_arg, help=JOBS_HELP)
    bank_arg(p)
    json_arg(p, "the results as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_demo)
