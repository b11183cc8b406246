"""hctrl plot episode|speed|training: figures of an episode, of several policies' speeds, of a training run."""

from __future__ import annotations

import argparse
from typing import Any

from hctrl_sumo.cli.args import Parser, add_command, bank_arg, episode_args, json_arg, print_path, with_bank


def _cmd_plot_episode(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_episode

    path = plot_episode(args.scenario, args.policy, args.seed, args.out, dataset_dir=args.dataset_dir,
                        agents=args.agents, duration=args.duration, progress=not args.no_progress,
                        env_config=with_bank(None, args.bank))
    print_path(path, args.json)
    return 0


def _cmd_plot_speed(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_speed

    path = plot_speed(args.scenario, args.policies, args.seed, args.out, dataset_dir=args.dataset_dir,
                      agents=args.agents, duration=args.duration, progress=not args.no_progress,
                      env_config=with_bank(None, args.bank))
    print_path(path, args.json)
    return 0


def _cmd_plot_training(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_training

    print_path(plot_training(args.run_dir, args.out), args.json)
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "plot", "Figures of an episode, of several policies' speeds, of a training run.",
             "hctrl plot episode --scenario roundabout --policy cilqr:3 --seed 0 --out episode.png")
    psub = p.add_subparsers(dest="plot_command", required=True, parser_class=Parser)
    q = add_command(psub, "episode", "Draw an episode: the map, the traffic and the ego's path coloured by the controller.\n"
                              "Three snapshots show every vehicle as an oriented box.",
             "hctrl plot episode --scenario roundabout --policy hctrl:models/roundabout/model.zip --seed 0 "
             "--out episode.png")
    episode_args(q)
    q.add_argument("--policy", required=True, help="hctrl:MODEL.zip, cilqr:K, fixed:NAME, random or sumo")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    bank_arg(q)
    q.set_defaults(func=_cmd_plot_episode)
    q = add_command(psub, "speed", "Plot speed along the route and progress over time, one curve per policy.\n"
                            "Every policy drives the same seeded test episode.",
             "hctrl plot speed --scenario roundabout --policies cilqr:3,cilqr:9 --seed 0 --out speed.png")
    episode_args(q)
    q.add_argument("--policies", required=True,
                   help="comma-separated: hctrl:MODEL.zip, cilqr:K, fixed:NAME, random, sumo")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    bank_arg(q)
    q.set_defaults(func=_cmd_plot_speed)
    q = add_command(psub, "training", "Plot a training run's evaluations against training steps.\n"
                               "Mean return, completion and collision rate, from DIR/evaluations.csv.", "hctrl plot training models/roundabout --out training.png")
    q.add_argument("run_dir", metavar="DIR", help="training run folder (with evaluations.csv)")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    json_arg(q, "the written file as one JSON object")
    q.set_defaults(func=_cmd_plot_training)
