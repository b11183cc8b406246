"""The main job out of the box: the shipped models against every baseline on the bundled scenarios.

For each bundled scenario it evaluates ``hctrl:models/<scenario>/model.zip`` and the baselines (``cilqr:3``,
``cilqr:9``, ``random``, ``sumo``) on the same seeded test episodes, writes ``results.{md,csv,json}``, and draws
one figure of each kind (the episode, the speed comparison, the shipped model's training curve) beside them.
With another bank (``hctrl demo --bank FILE.toml``) the baselines are that bank's members, each alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hctrl_sumo.agents.policies import ALL_FIXED
from hctrl_sumo.errors import PolicyError
from hctrl_sumo.paths import MODELS_DIR

SCENARIOS = ("intersection", "roundabout")
BASELINES = ("cilqr:3", "cilqr:9", "random", "sumo")
DEFAULT_BANK = "cilqr9"
"""The bank the shipped models were trained with: the paper's nine CILQR planners."""


def shipped_model(scenario: str) -> Path:
    """The shipped model of a bundled scenario (``models/<scenario>/model.zip``)."""
    path = MODELS_DIR / scenario / "model.zip"
    if not path.is_file():
        raise PolicyError(f"{path}: shipped model not found (train it with the command in models/README.md)")
    return path


def run_demo(out_dir: str | Path, episodes: int = 20, seed: int = 0, scenarios: tuple[str, ...] = SCENARIOS,
             progress: bool = True, jobs: int | None = None, bank: str | Path | None = None) -> dict[str, Any]:
    """Evaluate and plot every bundled scenario; return ``{scenario: results JSON}``.

    :param out_dir: folder receiving ``<scenario>/results.*`` and ``<scenario>/figures/*.png``.
    :param episodes: episodes per policy (default 20; Table I in docs/results.md uses 100).
    :param seed: episode i of every policy is reset with ``seed + i``.
    :param jobs: policies evaluated at once (default: the CPUs; see :func:`evaluate_scenario`).
    :param bank: a controller-bank spec (path or bundled name): every member of it alone, ``random`` and ``sumo``,
        with the shipped models where the bank is the one they were trained with (:func:`bank_record`'s digest).
    :raises ConfigError: a malformed bank (before any output).
    """
    from hctrl_sumo.eval.evaluate import evaluate_scenario
    from hctrl_sumo.eval.figures import demo_figures
    from hctrl_sumo.fileio import check_folder
    from hctrl_sumo.planning.bank import bank_record, resolve_bank_path

    models = {s: shipped_model(s) for s in scenarios}  # every model checked before any output
    env_config = None if bank is None else {"controllers": str(resolve_bank_path(bank).resolve())}
    record = bank_record(DEFAULT_BANK if bank is None else bank)
    with_models = record["digest"] == bank_record(DEFAULT_BANK)["digest"]
    baselines = BASELINES if bank is None else (ALL_FIXED, "random", "sumo")
    figure_policies = ["cilqr:3", "cilqr:9"] if bank is None else ["fixed:0", f"fixed:{len(record['names']) - 1}"]
    out = check_folder(out_dir)
    summary: dict[str, Any] = {}
    for scenario in scenarios:
        shipped = [f"hctrl:{models[scenario]}"] if with_models else []
        summary[scenario] = evaluate_scenario(scenario, None, ",".join([*shipped, *baselines]), episodes, seed,
                                              out / scenario, progress=progress, jobs=jobs, env_config=env_config)
        training = models[scenario].parent if with_models and (models[scenario].parent / "evaluations.csv").is_file() \
            else None
        demo_figures(out / scenario / "figures", scenario, ",".join([*shipped, *figure_policies]), seed,
                     training_dir=training, progress=progress, env_config=env_config)
    return summary
