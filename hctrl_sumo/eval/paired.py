"""Paired comparison: every policy against a reference policy on the same seeded episodes.

Episode ``i`` of every policy is the same episode (same recording, start frame, task, ego noise), so a policy's
return minus the reference's return, episode by episode, says more than two means side by side: the mean of those
differences, a paired bootstrap 95 % interval of it (resampling episodes, so both policies' returns of an episode
stay together), and how many episodes each did better in. An episode the simulator failed for either policy is left
out of both. The bootstrap draws from a generator with a fixed seed: the same episodes give the same interval.

Beside the return, each row pairs two more measures the same way (same resampling):

- the return discounted at the policy's gamma (:mod:`~hctrl_sumo.eval.objective`), both sides at that gamma: the
  objective training maximises, which, unlike the return, pays for completing sooner. It needs the per-step
  rewards of both episodes; where a record lacks them (journaled before they were kept) the row pairs nothing and
  ``missing`` counts those episodes;
- the time to complete, policy minus reference (negative: sooner), defined only where an episode completed: it is
  paired on the episodes both completed (``episodes``), and ``policy_only`` and ``reference_only`` count the
  episodes only one of them completed.

The per-episode best of the bank's fixed controllers (the most any choice of one controller per episode could
have got) is compared the same way when two or more ``cilqr:K`` policies were evaluated: per episode, the highest
return, the highest discounted return and the shortest time to complete among them (each measure on its own).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hctrl_sumo.agents.runspec import RunSpec
from hctrl_sumo.eval.metrics import EpisodeMetrics

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
TIE_TOLERANCE = 1e-9
"""Returns closer than this count as a tie (the same choices give the same return, bit for bit)."""
FIXED_PREFIX = "cilqr:"
ORACLE_NAME = "best cilqr:K per episode"
PAIRED_KEYS = ("episodes", "mean_diff", "ci_low", "ci_high", "better", "worse", "tied")


def is_fixed_controller(name: str) -> bool:
    """Whether policy ``name`` is one fixed controller of the bank (``cilqr:K``)."""
    return name.startswith(FIXED_PREFIX) and name != f"{FIXED_PREFIX}all"


def default_reference(results: Mapping[str, Mapping[str, Any]]) -> str | None:
    """The best single controller among the ``cilqr:K`` policies of ``results``, by mean return (the first of
    equals in table order); ``None`` when there is none."""
    fixed = [n for n in results if is_fixed_controller(n) and not math.isnan(results[n]["avg_return"])]
    return max(fixed, key=lambda n: results[n]["avg_return"]) if fixed else None


def bootstrap_interval(diffs: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``diffs`` (nan, nan when empty).

    :param diffs: per-episode differences.
    :param resamples: bootstrap resamples of the episodes, with replacement.
    :param seed: seed of the resampling generator (fixed: deterministic intervals).
    :param level: coverage of the interval.
    """
    n = len(diffs)
    if n == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = diffs[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    tail = 50.0 * (1.0 - level)
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(low), float(high)


def paired_row(returns: Sequence[float], reference: Sequence[float]) -> dict[str, Any]:
    """The comparison of per-episode ``returns`` with the ``reference``'s on the same episodes (keys
    :data:`PAIRED_KEYS`; ``better`` counts episodes where ``returns`` is higher)."""
    diffs = np.asarray(returns, dtype=float) - np.asarray(reference, dtype=float)
    diffs[np.abs(diffs) <= TIE_TOLERANCE] = 0.0  # a tie counts as no difference (not as float rounding's sign)
    low, high = bootstrap_interval(diffs)
    return {
        "episodes": int(diffs.size),
        "mean_diff": float(diffs.mean()) if diffs.size else math.nan,
        "ci_low": low,
        "ci_high": high,
        "better": int(np.sum(diffs > TIE_TOLERANCE)),
        "worse": int(np.sum(diffs < -TIE_TOLERANCE)),
        "tied": int(np.sum(np.abs(diffs) <= TIE_TOLERANCE)),
    }


def _discounted_row(policy: Sequence[float], reference: Sequence[float], gamma: float) -> dict[str, Any]:
    """Discounted returns paired, nan where a side's per-step rewards are unknown: nothing is paired then."""
    missing = sum(math.isnan(a) or math.isnan(b) for a, b in zip(policy, reference))
    row = paired_row([], []) if missing else paired_row(policy, reference)
    return {"gamma": gamma, **row, "missing": missing}


def _time_row(policy: Sequence[float | None], reference: Sequence[float | None]) -> dict[str, Any]:
    """Times to complete paired on the episodes both completed (None: not completed); ``sooner`` counts the
    episodes where ``policy`` completed in less time."""
    both = [(a, b) for a, b in zip(policy, reference) if a is not None and b is not None]
    row = paired_row([a for a, _ in both], [b for _, b in both])
    row["sooner"], row["later"] = row.pop("worse"), row.pop("better")
    row["policy_only"] = sum(a is not None and b is None for a, b in zip(policy, reference))
    row["reference_only"] = sum(a is None and b is not None for a, b in zip(policy, reference))
    return row


def _highest(values: Sequence[float]) -> float:
    """The largest of ``values``; nan where any is unknown (the best is then unknown too)."""
    return math.nan if any(math.isnan(v) for v in values) else max(values)


def paired_comparison(episodes: Mapping[str, Sequence[EpisodeMetrics]], reference: str,
                      gammas: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Every policy of ``episodes`` against ``reference`` on the episodes both finished.

    :param episodes: policy name -> its episode records, episode ``i`` at index ``i`` for every policy.
    :param reference: the policy compared against (a key of ``episodes``).
    :param gammas: policy name -> the discount of its discounted return (and of the reference's in its row);
        default the default run spec's gamma.
    :return: ``{"reference": name, "policies": {name: row}, "oracle": row or None}``, rows as :func:`paired_row`
        with ``discounted_return`` and ``time_to_complete`` rows of their own (see the module docstring).
    :raises KeyError: ``reference`` is not among ``episodes``.
    """
    gammas = gammas or {}
    default = RunSpec().gamma
    ref = episodes[reference]
    rows = {}
    for name, records in episodes.items():
        both = [(e, r) for e, r in zip(records, ref) if not e.failed and not r.failed]
        gamma = gammas.get(name, default)
        row = paired_row([e.episode_return for e, _ in both], [r.episode_return for _, r in both])
        row["discounted_return"] = _discounted_row([e.discounted(gamma) for e, _ in both],
                                                   [r.discounted(gamma) for _, r in both], gamma)
        row["time_to_complete"] = _time_row([e.time_to_complete for e, _ in both],
                                            [r.time_to_complete for _, r in both])
        rows[name] = row
    fixed = [n for n in episodes if is_fixed_controller(n)]
    oracle = None
    if len(fixed) >= 2:
        gamma = gammas.get(fixed[0], default)
        pairs = []
        for i, r in enumerate(ref):
            finished = [episodes[n][i] for n in fixed if not episodes[n][i].failed]
            if finished and not r.failed:
                pairs.append((finished, r))
        oracle = paired_row([max(e.episode_return for e in fin) for fin, _ in pairs],
                            [r.episode_return for _, r in pairs])
        oracle["discounted_return"] = _discounted_row(
            [_highest([e.discounted(gamma) for e in fin]) for fin, _ in pairs],
            [r.discounted(gamma) for _, r in pairs], gamma)
        oracle["time_to_complete"] = _time_row(
            [min((e.time_to_complete for e in fin if e.completed), default=None) for fin, _ in pairs],
            [r.time_to_complete for _, r in pairs])
    return {"reference": reference, "policies": rows, "oracle": oracle}
