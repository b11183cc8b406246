"""The main job out of the box: the shipped models against every baseline on the bundled scenarios.

For each bundled scenario it evaluates ``hctrl:models/<scenario>/model.zip`` and the baselines (``cilqr:3``,
``cilqr:9``, ``random``, ``sumo``) on the same seeded test episodes, writes ``results.{md,csv,json}``, and draws
one figure of each kind (the episode, the speed comparison, the shipped model's training curve) beside them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hctrl_sumo.errors import PolicyError
from hctrl_sumo.paths import MODELS_DIR

SCENARIOS = ("intersection", "roundabout")
BASELINES = ("cilqr:3", "cilqr:9", "random", "sumo")


def shipped_model(scenario: str) -> Path:
    """The shipped model of a bundled scenario (``models/<scenario>/model.zip``)."""
    path = MODELS_DIR / scenario / "model.zip"
    if not path.is_file():
        raise PolicyError(f"{path}: shipped model not found (train it with the command in models/README.md)")
    return path


def run_demo(out_dir: str | Path, episodes: int = 20, seed: int = 0, scenarios: tuple[str, ...] = SCENARIOS,
             progress: bool = True, jobs: int | None = None) -> dict[str, Any]:
    """Evaluate and plot every bundled scenario; return ``{scenario: results JSON}``.

    :param out_dir: folder receiving ``<scenario>/results.*`` and ``<scenario>/figures/*.png``.
    :param episodes: episodes per policy (default 20; Table I in docs/results.md uses 100).
    :param seed: episode i of every policy is reset with ``seed + i``.
    :param jobs: policies evaluated at once (default: the CPUs; see :func:`evaluate_scenario`).
    """
    from hctrl_sumo.eval.evaluate import evaluate_scenario
    from hctrl_sumo.eval.figures import demo_figures

    from hctrl_sumo.fileio import check_folder

    models = {s: shipped_model(s) for s in scenarios}  # every model checked before any output
    out = check_folder(out_dir)
    summary: dict[str, Any] = {}
    for scenario in scenarios:
        policies = ",".join([f"hctrl:{models[scenario]}", *BASELINES])
        summary[scenario] = evaluate_scenario(scenario, None, policies, episodes, seed, out / scenario,
                                              progress=progress, jobs=jobs)
        training = models[scenario].parent if (models[scenario].parent / "evaluations.csv").is_file() else None
        demo_figures(out / scenario / "figures", scenario, f"hctrl:{models[scenario]},cilqr:3,cilqr:9", seed,
                     training_dir=training, progress=progress)
    return summary
