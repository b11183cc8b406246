"""Episodes per second of ``hctrl evaluate`` on Ray against the local engine, on this machine.

The same evaluation (default: the shipped coordinator and the four Table I baselines, 20 episodes each) runs with
the local engine (``--jobs W``: W threads, one simulator process each) and with the Ray engine (W actors, one
simulator each, in a local Ray started once for the benchmark and not timed) for each W of ``--workers``, in
fresh folders; the anchor is the local engine with the same W. The tables must be byte-identical, or the benchmark
fails. Prints one JSON object on its last line; medians over ``--repeats`` rounds, each running the local engine,
then the Ray one.

Two Ray engines, each measured against local rounds of its own: ``ray``, actors started for each evaluation and
stopped after it, as ``hctrl evaluate`` does; ``ray_kept``, actors kept from one evaluation to the next
(:func:`~hctrl_sumo.eval.ray_engine.kept_actors`), so that only the first round starts them, as the local
engine's simulator fork server and imports stay in this process from one round to the next. With ``--commands``
every evaluation is an ``hctrl evaluate`` command of its own, as a user runs it: ``local``, and ``ray`` joining the
benchmark's Ray with ``--address``.

    python bench/distributed.py --json [--scenario intersection] [--episodes 20] [--workers 1,2] [--repeats 3]
                                       [--policies P,Q,...] [--duration S] [--commands]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hctrl_sumo.cluster import ray_session
from hctrl_sumo.eval.demo import BASELINES, shipped_model
from hctrl_sumo.eval.evaluate import evaluate_scenario
from hctrl_sumo.eval.ray_engine import kept_actors
from hctrl_sumo.fileio import json_text

RESULTS = ("results.md", "results.csv", "results.json")


def timed(args: argparse.Namespace, policies: str, engine: str, workers: int, out: Path) -> float:
    t0 = time.perf_counter()
    evaluate_scenario(args.scenario, None, policies, args.episodes, 0, out, progress=False, show=False,
                      env_config={"duration": args.duration} if args.duration else None, jobs=workers,
                      engine="local" if engine == "local" else "ray")
    return time.perf_counter() - t0


def timed_command(args: argparse.Namespace, policies: str, engine: str, workers: int, out: Path,
                  address: str) -> float:
    cmd = [sys.executable, "-m", "hctrl_sumo.cli", "evaluate", "--scenario", args.scenario, "--policies", policies,
           "--episodes", str(args.episodes), "--no-progress", "--out", str(out), "--jobs", str(workers),
           "--engine", engine]
    if engine == "ray":
        cmd += ["--address", address]
    if args.duration:
        config = out.parent / f"{out.name}.toml"
        config.write_text(f"duration = {args.duration}\n")
        cmd += ["--env-config", str(config)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"bench/distributed.py: `hctrl evaluate --engine {engine}` failed:\n{done.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", default="1,2", help="comma-separated numbers of workers (default 1,2)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--policies", help="comma-separated policy names (default: H-CtRL and the baselines)")
    parser.add_argument("--duration", type=float, help="episode time limit in s (default the scenario's)")
    parser.add_argument("--commands", action="store_true", help="each evaluation an `hctrl evaluate` command")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policies = args.policies or ",".join([f"hctrl:{shipped_model(args.scenario)}", *BASELINES])
    workers = [int(w) for w in args.workers.split(",")]
    n_episodes = args.episodes * len(policies.split(","))
    phases = ["ray"] if args.commands else ["ray", "ray_kept"]
    t0 = time.perf_counter()
    with ray_session(None, num_cpus=max(workers)) as ray, tempfile.TemporaryDirectory() as d:
        ray_start_s = time.perf_counter() - t0
        address = ray.get_runtime_context().gcs_address
        rows = {}
        for w in workers:
            row: dict[str, object] = {}
            for engine in phases:
                # each phase its own rounds of the local engine, then the Ray one: ray_kept's idle actors hold the
                # cluster's CPUs between its evaluations, which the actors of another Ray evaluation would wait for
                walls: dict[str, list[float]] = {"local": [], engine: []}
                with kept_actors() if engine == "ray_kept" else contextlib.nullcontext():
                    for k in range(args.repeats):
                        outs = {e: Path(d) / f"{engine}-{e}{w}-{k}" for e in walls}
                        for e, out in outs.items():
                            walls[e].append(timed_command(args, policies, e, w, out, address) if args.commands
                                            else timed(args, policies, e, w, out))
                        for f in RESULTS:
                            if (outs["local"] / f).read_bytes() != (outs[engine] / f).read_bytes():
                                sys.exit(f"bench/distributed.py: {f} differs between the local engine and {engine}")
                local, remote = statistics.median(walls["local"]), statistics.median(walls[engine])
                row[engine] = {"episodes_per_s_local": round(n_episodes / local, 3),
                               "episodes_per_s_ray": round(n_episodes / remote, 3),
                               "ray_vs_local": round(local / remote, 3),
                               "wall_s_all": {e: [round(t, 2) for t in v] for e, v in walls.items()}}
            rows[str(w)] = row
    result = {"scenario": args.scenario, "policies": policies, "episodes_per_policy": args.episodes,
              "duration_s": args.duration, "repeats": args.repeats, "commands": args.commands,
              "ray_start_s": round(ray_start_s, 1), "workers": rows}
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
