"""hctrl sweep: a grid of run spec values times seeds, chosen on the train split."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import (ENV_CONFIG_HELP, add_command, bank_arg, engine_args, json_arg, positive_int,
                                 print_json, seed_arg, with_bank)
from hctrl_sumo.cluster import check_engine


def _cmd_sweep(args: argparse.Namespace) -> int:
    check_engine(args.engine, args.address)
    from hctrl_sumo.agents.env_factory import env_config_for, env_id_for, load_env_config
    from hctrl_sumo.agents.runspec import load_run_spec
    from hctrl_sumo.eval.sweep import run_sweep

    overrides = with_bank(load_env_config(args.env_config) if args.env_config else None, args.bank)
    summary = run_sweep(env_id_for(args.scenario, args.dataset_dir),
                        env_config_for(args.scenario, args.dataset_dir, args.agents, overrides),
                        load_run_spec(args.spec), args.grid, args.seeds, args.timesteps, args.out,
                        engine=args.engine, address=args.address, cpus_per_trial=args.cpus_per_trial,
                        n_envs=args.n_envs, episodes=args.episodes, seed=args.seed, progress=not args.no_progress,
                        title=f"{args.scenario}: sweep")
    sys.stderr.write(f"{args.out}/sweep.md; chosen on the train split: {summary['best']} (in {args.out}/best)\n")
    if args.json:
        print_json(summary)
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "sweep", "Train each grid point of run spec values with each seed, and choose on the train split.",
             "hctrl sweep --scenario roundabout --grid gamma=0.9,0.95 --seeds 0-2 --timesteps 20000 --out sweeps/g")
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--spec", help="the run spec the grid's values are set on (default: the documented defaults)")
    p.add_argument("--env-config", metavar="FILE", help=ENV_CONFIG_HELP)
    bank_arg(p)
    p.add_argument("--grid", action="append", required=True, metavar="KEY=V1,V2",
                   help="run spec key and its values (repeat for a product grid), e.g. learning_rate=1e-4,5e-4")
    p.add_argument("--seeds", required=True, help="training seeds of every grid point: A-B, A or A,B,C")
    p.add_argument("--timesteps", type=positive_int, required=True, help="training steps of each trial")
    p.add_argument("--n-envs", type=positive_int, default=1, help="parallel envs of each trial (default 1)")
    p.add_argument("--out", required=True, help="sweep folder: trials/, selection/, best/, sweep.{md,csv,json}")
    engine_args(p, "the trials")
    p.add_argument("--cpus-per-trial", type=float, help="with --engine ray: CPUs per trial (default --n-envs)")
    p.add_argument("--episodes", type=positive_int, default=20, help="train-split episodes per trial (default 20)")
    p.add_argument("--seed", type=seed_arg, default=0, help="train-split episode i is reset with seed + i")
    json_arg(p, "the sweep's table as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=_cmd_sweep)
