"""CILQR against its IPOPT reference on the same finite-horizon problems, on one CPU core.

For each seeded scene (free road, following, crossing traffic, a stopped car ahead; 8 obstacles, road edges)
one controller of the bundled bank drives in closed loop, warm-started from its previous plan every 0.1 s. Every
warm-started replan is timed; at a few steps of each run the same problem is also solved by casadi/IPOPT (hard
constraints) from the same initial controls, and the two plans' objectives are compared. Every CILQR plan is
checked against every constraint of the problem.

    python bench/cilqr.py [--scenes 24] [--steps 30] [--json]

The last line of output is one JSON object: horizon_steps, obstacles, replan_ms {median, p95}, ipopt_ms {median},
speedup_vs_ipopt, cost_ratio_vs_ipopt {median, max}, constraint_violations (and a few more counts).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from hctrl_sumo.fileio import json_text
from hctrl_sumo.planning.bank import load_spec_file, make_controller
from hctrl_sumo.planning.benchmark import KINDS, Comparison, compare, make_world
from hctrl_sumo.planning.mpc_ipopt import IpoptSolver


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bank", default="cilqr9", help="controller bank spec (default: bundled cilqr9)")
    parser.add_argument("--scenes", type=int, default=24, help="seeded scenes, cycling through the kinds")
    parser.add_argument("--steps", type=int, default=30, help="closed-loop replans per scene")
    parser.add_argument("--compare-at", default="5,15,25", help="steps at which IPOPT solves the same problem")
    parser.add_argument("--obstacles", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core for both solvers
    spec = load_spec_file(args.bank)
    compare_at = tuple(int(k) for k in args.compare_at.split(","))
    ipopt = IpoptSolver(spec.solver.ipopt_max_iterations)
    # build IPOPT's problem and compile CILQR once before anything is timed
    warm = make_world(KINDS[0], 10**6 + args.seed, args.obstacles)
    compare(warm, make_controller(spec, spec.v_refs[-1]), ipopt, 2, (1,), Comparison())
    result = Comparison()
    for i in range(args.scenes):
        seed = args.seed + i
        kind = KINDS[i % len(KINDS)]
        v_ref = float(np.random.default_rng(seed).choice(spec.v_refs))
        before = (len(result.cost_ratio), result.violations)
        compare(make_world(kind, seed, args.obstacles), make_controller(spec, v_ref), ipopt, args.steps, compare_at,
                result)
        if not args.json:
            ratios = result.cost_ratio[before[0]:]
            print(f"scene {seed:3d} {kind:9s} v_ref {v_ref:3.0f}  cost ratio "
                  f"{', '.join(f'{r:.4f}' for r in ratios)}  violations {result.violations - before[1]}",
                  file=sys.stderr)
    replan = np.array(result.replan_ms)
    ipopt_ms = np.array(result.ipopt_ms)
    ratio = np.array(result.cost_ratio)
    out = {
        "horizon_steps": spec.horizon,
        "obstacles": args.obstacles,
        "scenes": args.scenes,
        "replans": int(len(replan)),
        "replan_ms": {"median": round(float(np.median(replan)), 4), "p95": round(float(np.percentile(replan, 95)), 4)},
        "ipopt_ms": {"median": round(float(np.median(ipopt_ms)), 3)},
        "speedup_vs_ipopt": round(float(np.median(ipopt_ms) / np.median(replan)), 1),
        "cost_ratio_vs_ipopt": {"median": round(float(np.median(ratio)), 5), "max": round(float(np.max(ratio)), 5)},
        "comparisons": int(len(ratio)),
        "ipopt_failures": result.ipopt_failures,
        "constraint_violations": result.violations,
        "controller_failures": result.controller_failures,
    }
    print(json_text(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
