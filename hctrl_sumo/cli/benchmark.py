"""hctrl benchmark: the policies on every map of an INTERACTION dataset folder, with fidelity and a report."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import (
    ENV_CONFIG_HELP,
    JOBS_HELP,
    add_command,
    bank_arg,
    engine_args,
    jobs_arg,
    json_arg,
    one_line,
    positive_int,
    print_json,
    seed_arg,
    with_bank,
)
from hctrl_sumo.cluster import check_engine


def _cmd_benchmark(args: argparse.Namespace) -> int:
    check_engine(args.engine, args.address)  # before the heavy imports: no Ray, or no cluster there, said at once
    from hctrl_sumo.envs.config import load_env_config
    from hctrl_sumo.eval.benchmark import run_benchmark
    from hctrl_sumo.eval.benchmark_summary import map_rows, score_rows

    overrides = with_bank(load_env_config(args.env_config) if args.env_config else None, args.bank)
    summary = run_benchmark(args.dataset_dir, args.out, maps=args.maps, policies=args.policies,
                            episodes=args.episodes, agents=args.agents.split(","), seed=args.seed,
                            env_config=overrides, jobs=args.jobs, engine=args.engine, address=args.address,
                            progress=not args.no_progress)
    if args.json:
        print_json(summary)
    else:
        for cells in score_rows(summary):
            sys.stdout.write("score  " + "  ".join(cells) + "\n")
        for cells in map_rows(summary):
            sys.stdout.write("  ".join(cells) + "\n")
        sys.stdout.write(f"report: {args.out}/index.html\n")
    failed = summary["failed"]
    if failed:
        causes = "; ".join(f"{n}: {summary['maps'][n]['error']}" for n in failed)
        sys.stderr.write(f"hctrl: error: {len(failed)} of {len(summary['maps'])} maps failed: {one_line(causes)}\n")
        return 2
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "benchmark", "Benchmark the policies on every map of an INTERACTION dataset folder.\n"
                                      "Per map with recordings: its conversion, each recording's fidelity (replayed "
                                      "and SUMO-driven), the policies in each agent mode (leave-one-recording-out, or "
                                      "the time split of a single recording); DIR/benchmark.{md,csv,json} and "
                                      "DIR/index.html. Exit status 2 when a map failed (its row says why).",
                    "hctrl benchmark --dataset-dir INTERACTION --out results/benchmark --jobs 2")
    p.add_argument("--dataset-dir", required=True, help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--out", required=True, help="folder for the summary, the report and every evaluation's journals")
    p.add_argument("--maps", default="*", metavar="GLOB",
                   help="the maps benchmarked, by name (default every map; as in a shell, a hidden one only by a "
                        "GLOB starting with .)")
    p.add_argument("--policies", default="cilqr:all,random,sumo",
                   help="comma-separated, as for hctrl evaluate (default cilqr:all,random,sumo: the whole bank, "
                        "random switching, SUMO's driver); add hctrl:MODEL.zip for a coordinator")
    p.add_argument("--episodes", type=positive_int, default=20,
                   help="episodes per fold (or time split) and agent mode (default 20)")
    p.add_argument("--agents", default="replay,reactive",
                   help="agent modes evaluated, comma-separated (default replay,reactive; fidelity is measured in both)")
    p.add_argument("--seed", type=seed_arg, default=0,
                   help="episode i of every evaluation is reset with seed + i; the episode figures use seed (default 0)")
    p.add_argument("--env-config", metavar="FILE", help=ENV_CONFIG_HELP)
    bank_arg(p)
    p.add_argument("--jobs", type=jobs_arg, help=JOBS_HELP)
    engine_args(p, "the episodes")
    json_arg(p, "the summary (benchmark.json) as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_benchmark)
