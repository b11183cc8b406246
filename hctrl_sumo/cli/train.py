"""hctrl train: the coordinator (Double DQN on stable-baselines3) on a scenario's recordings."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import (
    ENV_CONFIG_HELP,
    FOLD_HELP,
    add_command,
    bank_arg,
    device_arg,
    fold_arg,
    json_arg,
    print_json,
    seed_arg,
    with_bank,
)


def _cmd_train(args: argparse.Namespace) -> int:
    import dataclasses
    import shlex

    from hctrl_sumo.agents.env_factory import scenario_envs
    from hctrl_sumo.agents.runspec import load_run_spec, with_overrides
    from hctrl_sumo.agents.train import last_evaluation, resume, train
    from hctrl_sumo.envs.config import load_env_config
    from hctrl_sumo.errors import ConfigError

    command = shlex.join(["hctrl", *sys.argv[1:]])
    progress = not (args.no_progress or args.json)
    if args.resume:
        for given, option in ((args.env_config, "--env-config"), (args.set, "--set"), (args.spec, "--spec"),
                              (args.bank, "--bank")):
            if given:
                raise ConfigError(f"hctrl train --resume keeps the run's spec and env config; drop {option}")
        path = resume(args.resume, progress=progress, timesteps=args.timesteps, command=command,
                      device=args.device)
    else:
        missing = [f"--{k}" for k in ("scenario", "timesteps", "out") if getattr(args, k) is None]
        if missing:
            raise ConfigError(f"hctrl train needs {', '.join(missing)} (or --resume DIR)")
        spec = load_run_spec(args.spec)
        if args.algo:
            spec = dataclasses.replace(spec, algo=args.algo)
        spec = with_overrides(spec, args.set or ())
        overrides = with_bank(load_env_config(args.env_config) if args.env_config else None, args.bank)
        envs = scenario_envs(args.scenario, args.dataset_dir, args.agents, overrides, args.fold)
        path = train(*envs[0], spec, args.timesteps, args.n_envs, args.seed, args.out, progress=progress,
                     command=command, more_envs=envs[1:], device=args.device, init=args.init)
    evaluation = last_evaluation(path.parent)
    if args.json:
        print_json({"model": str(path), "evaluation": evaluation})
    elif evaluation is None:
        sys.stdout.write(f"{path}\n")
    else:
        sys.stdout.write(f"{path}: last evaluation at {evaluation['timesteps']} steps, mean return "
                         f"{evaluation['mean_return']:.3f}, completion {evaluation['completion_rate']:.2f}, "
                         f"collision {evaluation['collision_rate']:.2f} ({evaluation['episodes']} episodes)\n")
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "train", "Train the coordinator (Double DQN on stable-baselines3) on a scenario's recordings.\n"
                           "Checkpoints, evaluations on the training split and TensorBoard logs go to the run folder.",
             "hctrl train --scenario roundabout --spec models/run.toml --set learning_rate=1e-3 --timesteps 70000 "
             "--out runs/roundabout")
    p.add_argument("--scenario", help="bundled scenario (intersection, roundabout) or one of --dataset-dir; "
                                      "several, comma-separated, train one coordinator in all (one env each "
                                      "with --n-envs, a multiple of their number)")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--spec", help="run spec TOML ([run] table; default: hctrl_sumo/agents/default_run.toml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="one run spec key for this run, checked like the spec file (repeatable), e.g. gamma=0.9")
    p.add_argument("--env-config", metavar="FILE", help=ENV_CONFIG_HELP)
    bank_arg(p)
    p.add_argument("--algo", choices=("ddqn", "dqn"), help="override the spec's algorithm")
    p.add_argument("--fold", metavar="K", type=fold_arg, help=FOLD_HELP)
    p.add_argument("--timesteps", type=int, help="total coordinator steps (with --resume: a new total)")
    p.add_argument("--n-envs", type=int, default=1, help="parallel environments, one process each (default 1)")
    p.add_argument("--seed", type=seed_arg, default=0, help="random seed (default 0)")
    p.add_argument("--device", type=device_arg, default="cpu",
                   help="torch device of the network: cpu (default; one env is then deterministic), cuda, auto")
    p.add_argument("--out", help="run folder: model.zip, best_model.zip, evaluations.{csv,npz}, checkpoints/, tb/")
    p.add_argument("--resume", metavar="DIR", help="continue the interrupted run in DIR from its last checkpoint")
    p.add_argument("--init", metavar="MODEL.zip", help="start from this model's network weights (fine-tuning)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    json_arg(p, "the model's path and the last evaluation as one JSON object")
    p.set_defaults(func=_cmd_train)
