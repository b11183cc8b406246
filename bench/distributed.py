"""Episodes per second of ``hctrl evaluate`` on Ray against the local engine, on this machine.

The same evaluation (default: the shipped coordinator and the four Table I baselines, 20 episodes each) runs with
the local engine (``--jobs W``: W threads, one simulator process each) and with the Ray engine (W actors, one
simulator each, in a local Ray started once for the benchmark and not timed) for each W of ``--workers``, in
fresh folders; the anchor is the local engine with the same W. The tables must be byte-identical, or the benchmark
fails. Prints one JSON object on its last line; medians over ``--repeats`` pairs of runs.

    python bench/distributed.py --json [--scenario intersection] [--episodes 20] [--workers 1,2] [--repeats 3]
                                       [--policies P,Q,...] [--duration S]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hctrl_sumo.cluster import ray_session
from hctrl_sumo.eval.demo import BASELINES, shipped_model
from hctrl_sumo.eval.evaluate import evaluate_scenario
from hctrl_sumo.fileio import json_text


def timed(args: argparse.Namespace, policies: str, engine: str, workers: int, out: Path) -> float:
    t0 = time.perf_counter()
    evaluate_scenario(args.scenario, None, policies, args.episodes, 0, out, progress=False, show=False,
                      env_config={"duration": args.duration} if args.duration else None, jobs=workers, engine=engine)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", default="1,2", help="comma-separated numbers of workers (default 1,2)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--policies", help="comma-separated policy names (default: H-CtRL and the baselines)")
    parser.add_argument("--duration", type=float, help="episode time limit in s (default the scenario's)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policies = args.policies or ",".join([f"hctrl:{shipped_model(args.scenario)}", *BASELINES])
    workers = [int(w) for w in args.workers.split(",")]
    n_episodes = args.episodes * len(policies.split(","))
    t0 = time.perf_counter()
    with ray_session(None, num_cpus=max(workers)), tempfile.TemporaryDirectory() as d:
        ray_start_s = time.perf_counter() - t0
        rows = {}
        for w in workers:
            walls: dict[str, list[float]] = {"local": [], "ray": []}
            for k in range(args.repeats):
                outs = {engine: Path(d) / f"{engine}{w}-{k}" for engine in walls}
                for engine, out in outs.items():
                    walls[engine].append(timed(args, policies, engine, w, out))
                for f in ("results.md", "results.csv", "results.json"):
                    if (outs["local"] / f).read_bytes() != (outs["ray"] / f).read_bytes():
                        sys.exit(f"bench/distributed.py: {f} differs between the local and the Ray engine")
            local, ray = statistics.median(walls["local"]), statistics.median(walls["ray"])
            rows[str(w)] = {"episodes_per_s_local": round(n_episodes / local, 3),
                            "episodes_per_s_ray": round(n_episodes / ray, 3),
                            "ray_vs_local": round(local / ray, 3),
                            "wall_s_all": {e: [round(t, 2) for t in v] for e, v in walls.items()}}
    result = {"scenario": args.scenario, "policies": policies, "episodes_per_policy": args.episodes,
              "duration_s": args.duration, "repeats": args.repeats, "ray_start_s": round(ray_start_s, 1),
              "workers": rows}
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
