"""The ``hctrl`` command. Thin: it parses arguments and calls the stages.

Each sub-command is one ``_cmd_*`` function registered in :func:`build_parser`. A user's mistake
(:class:`~hctrl_sumo.errors.HctrlError`) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from hctrl_sumo.cli_args import (ENV_CONFIG_HELP, FOLD_HELP, JOBS_HELP, Parser, add_command, device_arg, engine_args,
                                 fold_arg, frames_arg, jobs_arg, json_arg, one_line, positive_int, seed_arg)
from hctrl_sumo.cluster import check_engine
from hctrl_sumo.errors import EnvironmentCrash, HctrlError


def _print_json(obj: Any) -> None:
    from hctrl_sumo.fileio import json_text

    sys.stdout.write(json_text(obj) + "\n")


def _print_path(path: object, as_json: bool) -> None:
    """The file a command wrote, on stdout: the path alone, or ``{"path": ...}`` with ``--json``."""
    if as_json:
        _print_json({"path": str(path)})
    else:
        sys.stdout.write(f"{path}\n")


def _cmd_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hctrl_sumo.errors import MapError
    from hctrl_sumo.maps.convert import convert_folder, convert_map

    if Path(args.map).is_dir():
        return _convert_folder(convert_folder(args.map, args.out), args.json)
    report = convert_map(args.map, args.out)
    if args.json:
        _print_json(report.to_json())
    else:
        r = report.to_json()
        sys.stdout.write(
            f"{report.net}: {r['lanelets_mapped']}/{r['lanelets']} lanelets mapped, "
            f"{r['successors_connected']}/{r['routing_successors']} successors connected, "
            f"max centreline deviation {r['max_centerline_deviation_m']:.3f} m\n"
        )
    if report.problems:
        raise MapError(f"{args.map}: converted into {report.net}, but {'; '.join(report.problems)}")
    return 0


_CONVERT_COLUMNS = ("map", "lanelets", "mapped", "successors", "connected", "deviation", "seconds", "status")


def _convert_folder(results: Any, as_json: bool) -> int:
    """Print a row (or a JSON object) per map as it is converted; a MapError naming the failed ones at the end."""
    from hctrl_sumo.errors import MapError

    failed = []
    if not as_json:
        sys.stdout.write(("{:40s} {:>8s} {:>6s} {:>10s} {:>9s} {:>9s} {:>7s}  {}\n").format(*_CONVERT_COLUMNS))
    for osm, result in results:
        if isinstance(result, MapError):
            failed.append(osm.name)
            row = {"map": str(osm), "status": "failed", "error": one_line(result)}
            cells = [osm.name, "-", "-", "-", "-", "-", "-", f"failed: {one_line(result)}"]
        else:
            r = result.to_json()
            row = {**r, "status": "failed" if result.problems else "ok"}
            if result.problems:
                failed.append(osm.name)
            cells = [osm.name, r["lanelets"], r["lanelets_mapped"], r["routing_successors"], r["successors_connected"],
                     f"{r['max_centerline_deviation_m']:.3f}", f"{r['seconds']:.2f}",
                     "failed: " + "; ".join(result.problems) if result.problems else "ok"]
        if as_json:
            _print_json(row)
        else:
            sys.stdout.write("{:40s} {:>8} {:>6} {:>10} {:>9} {:>9} {:>7}  {}\n".format(*cells))
        sys.stdout.flush()
    if failed:
        raise MapError(f"{len(failed)} map(s) failed to convert: {', '.join(failed)}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    import dataclasses
    import shlex

    from hctrl_sumo.agents.env_factory import scenario_envs
    from hctrl_sumo.envs.config import load_env_config
    from hctrl_sumo.agents.runspec import load_run_spec, with_overrides
    from hctrl_sumo.agents.train import last_evaluation, resume, train
    from hctrl_sumo.errors import ConfigError

    command = shlex.join(["hctrl", *sys.argv[1:]])
    progress = not (args.no_progress or args.json)
    if args.resume:
        for given, option in ((args.env_config, "--env-config"), (args.set, "--set"), (args.spec, "--spec")):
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
        overrides = load_env_config(args.env_config) if args.env_config else None
        envs = scenario_envs(args.scenario, args.dataset_dir, args.agents, overrides, args.fold)
        path = train(*envs[0], spec, args.timesteps, args.n_envs, args.seed, args.out, progress=progress,
                     command=command, more_envs=envs[1:], device=args.device, init=args.init)
    evaluation = last_evaluation(path.parent)
    if args.json:
        _print_json({"model": str(path), "evaluation": evaluation})
    elif evaluation is None:
        sys.stdout.write(f"{path}\n")
    else:
        sys.stdout.write(f"{path}: last evaluation at {evaluation['timesteps']} steps, mean return "
                         f"{evaluation['mean_return']:.3f}, completion {evaluation['completion_rate']:.2f}, "
                         f"collision {evaluation['collision_rate']:.2f} ({evaluation['episodes']} episodes)\n")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    check_engine(args.engine, args.address)  # before the heavy imports: no Ray, or no cluster there, said at once
    from hctrl_sumo.envs.config import load_env_config
    from hctrl_sumo.eval.evaluate import evaluate_scenario

    overrides = load_env_config(args.env_config) if args.env_config else None
    result = evaluate_scenario(args.scenario, args.dataset_dir, args.policies, args.episodes, args.seed, args.out,
                               agents=args.agents, progress=not args.no_progress, split=args.split,
                               env_config=overrides, jobs=args.jobs, reference=args.reference, fold=args.fold,
                               engine=args.engine, address=args.address)
    if args.json:
        _print_json(result)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    check_engine(args.engine, args.address)
    from hctrl_sumo.agents.env_factory import env_config_for, env_id_for, load_env_config
    from hctrl_sumo.agents.runspec import load_run_spec
    from hctrl_sumo.eval.sweep import run_sweep

    overrides = load_env_config(args.env_config) if args.env_config else None
    summary = run_sweep(env_id_for(args.scenario, args.dataset_dir),
                        env_config_for(args.scenario, args.dataset_dir, args.agents, overrides),
                        load_run_spec(args.spec), args.grid, args.seeds, args.timesteps, args.out,
                        engine=args.engine, address=args.address, cpus_per_trial=args.cpus_per_trial,
                        n_envs=args.n_envs, episodes=args.episodes, seed=args.seed, progress=not args.no_progress,
                        title=f"{args.scenario}: sweep")
    sys.stderr.write(f"{args.out}/sweep.md; chosen on the train split: {summary['best']} (in {args.out}/best)\n")
    if args.json:
        _print_json(summary)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.demo import run_demo

    summary = run_demo(args.out, episodes=args.episodes, seed=args.seed, progress=not args.no_progress,
                       jobs=args.jobs)
    sys.stderr.write(f"tables and figures in {args.out}/<scenario>/\n")
    if args.json:
        _print_json(summary)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from hctrl_sumo.sim.runner import run_recording

    report = run_recording(args.scenario, args.track_file, dataset_dir=args.dataset_dir, agents=args.agents,
                           frames=args.frames, seed=args.seed).as_dict()
    if args.json:
        _print_json(report)
        return 0
    routes = report.pop("routes", {})
    for key, value in report.items():
        sys.stdout.write(f"{key}: {value}\n")
    for name, r in routes.items():
        q = r["travel_time_ratio"]
        sys.stdout.write(f"route {name}: {r['vehicles']} vehicles, {r['arrived_on_time']} on time, travel-time "
                         f"ratio median {q['median']} (p10 {q['p10']}, p90 {q['p90']})\n")
    return 0


def _cmd_scenarios_generate(args: argparse.Namespace) -> int:
    from hctrl_sumo.sim.generate import generate_scenario

    g = generate_scenario(args.scenario, args.out, dataset_dir=args.dataset_dir, track_file=args.track_file,
                          seed=args.seed)
    if args.json:
        _print_json({"net": str(g.net), "routes": str(g.routes), "config": str(g.config), "vehicles": g.vehicles,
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
        _print_json(summary)
    return 0


def _cmd_plot_episode(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_episode

    path = plot_episode(args.scenario, args.policy, args.seed, args.out, dataset_dir=args.dataset_dir,
                        agents=args.agents, duration=args.duration, progress=not args.no_progress)
    _print_path(path, args.json)
    return 0


def _cmd_plot_speed(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_speed

    path = plot_speed(args.scenario, args.policies, args.seed, args.out, dataset_dir=args.dataset_dir,
                      agents=args.agents, duration=args.duration, progress=not args.no_progress)
    _print_path(path, args.json)
    return 0


def _cmd_plot_training(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.figures import plot_training

    _print_path(plot_training(args.run_dir, args.out), args.json)
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from hctrl_sumo.eval.video import render_episode

    path, trace = render_episode(args.scenario, args.policy, args.seed, args.out, dataset_dir=args.dataset_dir,
                                 agents=args.agents, duration=args.duration, fps=args.fps,
                                 progress=not args.no_progress)
    if args.json:
        _print_json({"path": str(path), "frames": len(trace.frames), "steps": trace.steps, "outcome": trace.outcome})
    else:
        sys.stdout.write(f"{path}: {len(trace.frames)} frames, {trace.steps} steps, {trace.outcome}\n")
    return 0


def _episode_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--seed", type=seed_arg, default=0, help="the episode's reset seed, test split (default 0)")
    p.add_argument("--duration", type=float, help="episode time limit in s (default the environment's)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    json_arg(p, "the result (the file written) as one JSON object")


def build_parser() -> argparse.ArgumentParser:
    from hctrl_sumo import __version__

    parser = Parser(prog="hctrl", description="Safe hierarchical behaviour planning in recorded traffic, on SUMO."
                     "\n\nexample:\n  hctrl demo --episodes 20 --out demo",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"hctrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    # One block per sub-command: p = add_command(sub, name, what, example); arguments; p.set_defaults(func=_cmd_name).
    p = add_command(sub, "convert", "Convert a Lanelet2 map, or every map of a folder, into SUMO networks in the map's x/y.",
             "hctrl convert maps/hctrl_roundabout.osm --out nets/")
    p.add_argument("map", help="Lanelet2 .osm map (INTERACTION conventions), or a folder: each of its .osm maps")
    p.add_argument("--out", required=True, help="output folder for <stem>.net.xml, plain XML and <stem>.lanes.json")
    json_arg(p, "the conversion report as one JSON object (a folder: one per map, one a line)")
    p.set_defaults(func=_cmd_convert)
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
    p.add_argument("--split", choices=("test", "train"), default="test",
                   help="test recordings (default; Table I), or training recordings: where to choose between "
                        "models or planner settings, so that test only reports the choice")
    p.add_argument("--fold", metavar="K", type=fold_arg, help=FOLD_HELP)
    p.add_argument("--jobs", type=jobs_arg, help=JOBS_HELP)
    engine_args(p, "the episodes")
    json_arg(p, "the results as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate)
    p = add_command(sub, "sweep", "Train each grid point of run spec values with each seed, and choose on the train split.",
             "hctrl sweep --scenario roundabout --grid gamma=0.9,0.95 --seeds 0-2 --timesteps 20000 --out sweeps/g")
    p.add_argument("--scenario", required=True, help="bundled scenario (intersection, roundabout) or of --dataset-dir")
    p.add_argument("--dataset-dir", help="INTERACTION dataset folder (maps/, recorded_trackfiles/)")
    p.add_argument("--agents", choices=("replay", "reactive"), help="recorded traffic replayed or SUMO-driven")
    p.add_argument("--spec", help="the run spec the grid's values are set on (default: the documented defaults)")
    p.add_argument("--env-config", metavar="FILE", help=ENV_CONFIG_HELP)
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
    p = add_command(sub, "demo", "Run the main job: the shipped models against every baseline on the bundled scenarios.\n"
                          "Writes the results tables and figures of each scenario.", "hctrl demo --episodes 20 --out demo")
    p.add_argument("--out", default="demo", help="folder for <scenario>/results.* and figures (default demo/)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy and scenario (default 20)")
    p.add_argument("--seed", type=seed_arg, default=0, help="episode i is reset with seed + i (default 0)")
    p.add_argument("--jobs", type=jobs_arg, help=JOBS_HELP)
    json_arg(p, "the results as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_demo)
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
    p = add_command(sub, "plot", "Figures of an episode, of several policies' speeds, of a training run.",
             "hctrl plot episode --scenario roundabout --policy cilqr:3 --seed 0 --out episode.png")
    psub = p.add_subparsers(dest="plot_command", required=True, parser_class=Parser)
    q = add_command(psub, "episode", "Draw an episode: the map, the traffic and the ego's path coloured by the controller.\n"
                              "Three snapshots show every vehicle as an oriented box.",
             "hctrl plot episode --scenario roundabout --policy hctrl:models/roundabout/model.zip --seed 0 "
             "--out episode.png")
    _episode_args(q)
    q.add_argument("--policy", required=True, help="hctrl:MODEL.zip, cilqr:K, random or sumo")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    q.set_defaults(func=_cmd_plot_episode)
    q = add_command(psub, "speed", "Plot speed along the route and progress over time, one curve per policy.\n"
                            "Every policy drives the same seeded test episode.",
             "hctrl plot speed --scenario roundabout --policies cilqr:3,cilqr:9 --seed 0 --out speed.png")
    _episode_args(q)
    q.add_argument("--policies", required=True, help="comma-separated: hctrl:MODEL.zip, cilqr:K, random, sumo")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    q.set_defaults(func=_cmd_plot_speed)
    q = add_command(psub, "training", "Plot a training run's evaluations against training steps.\n"
                               "Mean return, completion and collision rate, from DIR/evaluations.csv.", "hctrl plot training models/roundabout --out training.png")
    q.add_argument("run_dir", metavar="DIR", help="training run folder (with evaluations.csv)")
    q.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    json_arg(q, "the written file as one JSON object")
    q.set_defaults(func=_cmd_plot_training)
    p = add_command(sub, "render", "Render a video of an episode, one frame per coordinator step.\n"
                            "Each frame shows the time, speed, progress and the controller chosen.",
             "hctrl render --scenario roundabout --policy cilqr:3 --seed 0 --out episode.gif")
    _episode_args(p)
    p.add_argument("--policy", required=True, help="hctrl:MODEL.zip, cilqr:K, random or sumo")
    p.add_argument("--fps", type=float, default=2.0, help="frames (coordinator steps) per second (default 2)")
    p.add_argument("--out", required=True, help="video file (.gif or .mp4)")
    p.set_defaults(func=_cmd_render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HctrlError as exc:
        sys.stderr.write(f"hctrl: error: {one_line(exc)}\n")
        return 2
    except EnvironmentCrash as exc:  # a bug inside an environment's process: its cause, not its traceback
        sys.stderr.write(f"hctrl: internal error: {one_line(exc)}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("hctrl: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
