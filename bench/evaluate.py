"""Wall time of ``hctrl evaluate`` with ``--jobs N`` episodes side by side, against one at a time.

Both runs evaluate the same policies (default: the shipped coordinator and the four Table I baselines; e.g.
``--policies cilqr:9`` for one policy alone, as in a validation run) on the same seeded test episodes of a
bundled scenario, in fresh folders; the anchor is ``jobs=1`` (one episode after the other). The two tables must be
byte-identical, or the benchmark fails. Prints one JSON object on its last line; medians over ``--repeats`` pairs
of runs.

    python bench/evaluate.py --json [--scenario intersection] [--episodes 6] [--jobs 2] [--repeats 3]
                                    [--policies P,Q,...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hctrl_sumo.eval.demo import BASELINES, shipped_model
from hctrl_sumo.eval.evaluate import available_cpus, evaluate_scenario
from hctrl_sumo.fileio import json_text


def timed(scenario: str, policies: str, episodes: int, jobs: int, out: Path) -> float:
    t0 = time.perf_counter()
    evaluate_scenario(scenario, None, policies, episodes, 0, out, progress=False, show=False, jobs=jobs)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--jobs", type=int, default=available_cpus())
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--policies", help="comma-separated policy names (default: H-CtRL and the baselines)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policies = args.policies or ",".join([f"hctrl:{shipped_model(args.scenario)}", *BASELINES])
    one, side = [], []
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.repeats):
            a, b = Path(d) / f"one{k}", Path(d) / f"side{k}"
            one.append(timed(args.scenario, policies, args.episodes, 1, a))
            side.append(timed(args.scenario, policies, args.episodes, args.jobs, b))
            for f in ("results.md", "results.csv", "results.json"):
                if (a / f).read_bytes() != (b / f).read_bytes():
                    sys.exit(f"bench/evaluate.py: {f} differs between jobs=1 and jobs={args.jobs}")
    t_one, t_side = statistics.median(one), statistics.median(side)
    result = {"scenario": args.scenario, "policies": policies, "episodes_per_policy": args.episodes,
              "jobs": args.jobs, "wall_s_side_by_side": round(t_side, 2), "wall_s_one_at_a_time": round(t_one, 2),
              "speedup_vs_one_at_a_time": round(t_one / t_side, 3), "repeats": args.repeats,
              "wall_s_all": {"one_at_a_time": [round(t, 2) for t in one], "side_by_side": [round(t, 2) for t in side]}}
    print(json_text(result) if args.json else json_text(result, indent=2))


if __name__ == "__main__":
    main()
