"""hctrl evaluate: policies on the same seeded test episodes (Table I)."""

from __future__ import annotations

import argparse
from typing import Any

from hctrl_sumo.cli.args import (
    ENV_CONFIG_HELP,
    FOLD_HELP,
    JOBS_HELP,
    add_command,
    bank_arg,
    engine_args,
    fold_arg,
    jobs_arg,
    json_arg,
    print_json,
    seed_arg,
    with_bank,
)
from hctrl_sumo.cluster import check_engine


def _cmd_evaluate(args: argparse.Namespace) -> int:
    check_engine(args.engine, args.address)  # before the heavy imports: no Ray, or no cluster there, said at once
    from hctrl_sumo.envs.config import load_env_config
    from hctrl_sumo.eval.evaluate import evaluate_scenario

    overrides = with_bank(load_env_config(args.env_config) if args.env_config else None, args.bank)
    result = evaluate_scenario(args.scenario, args.dataset_dir, args.policies, args.episodes, args.seed, args.out,
                               agents=args.agents, progress=not args.no_progress, split=args.split,
                               env_config=overrides, jobs=args.jobs, reference=args.reference, fold=args.fold,
                               engine=args.engine, address=args.address)
    if args.json:
        print_json(result)
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "evaluate", "Evaluate policies on the same seeded test episodes (Table I).\n"
                              "The results table is written as Markdown, CSV and JSON and printed.",
             "hctrl evaluate --scenario roundabout --policies hctrl:models/roundabout/model.zip,cilqr:3,random "
             "--episodes 100 --out results/roundabout")
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--policies", required=True,
                   help="comma-separated: hctrl:MODEL.zip, hctrl+MODE:MODEL.zip (MODE failure or plan: the model's "
                        "choice among the controllers whose plan does not fail), cilqr:K, cilqr+MODE:K (K unless that "
                        "rules it out), cilqr:all (every controller of the bank), random, sumo")
    p.add_argument("--reference", metavar="POLICY",
                   help="the policy every other is compared with on the same episodes (paired bootstrap 95 %% "
                        "interval of the return difference; default the best cilqr:K evaluated, by mean return)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per policy (default 100)")
    p.add_argument("--seed", type=seed_arg, default=0, help="episode i is reset with seed + i (default 0)")
    p.add_argument("--out", required=True, help="folder for results.{md,csv,json} and episodes/ journals")
    p.add_argument("--env-config", metavar="FILE", help=ENV_CONFIG_HELP)
    bank_arg(p)
    p.add_argument("--split", choices=("test", "train"), default="test",
                   help="test recordings (default; Table I), or training recordings: where to choose between "
                        "models or planner settings, so that test only reports the choice")
    p.add_argument("--fold", metavar="K", type=fold_arg, help=FOLD_HELP)
    p.add_argument("--jobs", type=jobs_arg, help=JOBS_HELP)
    engine_args(p, "the episodes")
    json_arg(p, "the results as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate)
