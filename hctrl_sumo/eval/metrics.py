"""Per-episode metrics from the coordinator env's infos, and their aggregation per policy.

Each coordinator step's ``info`` carries ``crashed``, ``completed``, ``progress``, ``end`` (why it ended) and
``info["substeps"]``: equal-length arrays over the step's 0.1 s sub-steps, of which these are used:
``t`` (s), ``accel`` (m/s^2, longitudinal) and ``ttc`` (s, to the most critical vehicle, inf if none).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hctrl_sumo.agents.runspec import RunSpec

Z_95 = 1.959963984540054  # two-sided 95 % normal quantile
SUBSTEP_S = 0.1  # sub-step length used when an episode has a single sub-step to measure it from


@dataclass(frozen=True)
class EpisodeMetrics:
    """One episode of one policy.

    :param episode: index i of the episode (reset with seed + i).
    :param seed: the env's reset seed.
    :param failed: the simulator failed (the episode says nothing about the policy and is left out of the rates).
    :param reason: why it ended: the env's ``end`` (e.g. collision), ``completed``, ``time limit``, or
        the simulator's error for a failed episode.
    :param episode_return: sum of rewards.
    :param steps: coordinator steps.
    :param crashed: ended in a collision.
    :param completed: reached the end of its route.
    :param duration: simulated time of the episode (s).
    :param time_to_complete: ``duration`` when completed, else None (s).
    :param progress: route progress at the end (0..1).
    :param min_ttc: smallest time-to-collision over all sub-steps (s; inf if never on a collision course).
    :param peak_decel: largest deceleration, i.e. ``max(-accel)``, 0 if it never braked (m/s^2).
    :param rms_jerk: root mean square of d(accel)/dt over the episode (m/s^3).
    :param rewards: the reward of each coordinator step, from which the return discounted at any gamma follows
        (:func:`discounted_return`); None where they were not kept (records journaled before they were).
    """

    episode: int
    seed: int
    failed: bool = False
    reason: str | None = None
    episode_return: float = 0.0
    steps: int = 0
    crashed: bool = False
    completed: bool = False
    duration: float = math.nan
    time_to_complete: float | None = None
    progress: float = math.nan
    min_ttc: float = math.nan
    peak_decel: float = math.nan
    rms_jerk: float = math.nan
    rewards: tuple[float, ...] | None = None

    def to_json(self) -> dict[str, Any]:
        """A JSON-safe dict (non-finite floats as the strings ``inf``, ``-inf``, ``nan``)."""
        return {k: _encode(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EpisodeMetrics:
        """Inverse of :meth:`to_json`."""
        fields = {k: _decode(v) for k, v in data.items()}
        if fields.get("rewards") is not None:
            fields["rewards"] = tuple(float(r) for r in fields["rewards"])
        return cls(**fields)

    def discounted(self, gamma: float) -> float:
        """The return discounted at ``gamma`` per coordinator step; nan where the rewards were not kept."""
        return math.nan if self.rewards is None else discounted_return(self.rewards, gamma)


def discounted_return(rewards: Sequence[float], gamma: float) -> float:
    """``sum_k gamma**k * rewards[k]``: the objective a Q-learner with discount ``gamma`` maximises (0 when
    empty)."""
    r = np.asarray(rewards, dtype=float)
    return float(np.sum(r * gamma ** np.arange(r.size)))


def _encode(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def _decode(v: Any) -> Any:
    return float(v) if v in ("inf", "-inf", "nan") else v


def failed_episode(episode: int, seed: int, reason: str, steps: int = 0) -> EpisodeMetrics:
    """The record of an episode the simulator could not finish."""
    return EpisodeMetrics(episode=episode, seed=seed, failed=True, reason=reason, steps=steps)


def episode_metrics(
    episode: int, seed: int, rewards: Sequence[float], infos: Sequence[Mapping[str, Any]], truncated: bool = False
) -> EpisodeMetrics:
    """Metrics of a finished episode from its per-step rewards and infos (reset info excluded).

    :param episode: the episode index.
    :param seed: its reset seed.
    :param rewards: the reward of each coordinator step.
    :param infos: the ``info`` of each coordinator step.
    :param truncated: the episode hit the time limit.
    """
    last = infos[-1] if infos else {}
    crashed, completed = bool(last.get("crashed", False)), bool(last.get("completed", False))
    if completed:
        reason = "completed"
    elif last.get("end"):
        reason = str(last["end"])
    elif crashed:
        reason = "collision"
    else:
        reason = "time limit" if truncated else None
    subs = [i["substeps"] for i in infos if "substeps" in i and len(i["substeps"]["t"])]
    duration = min_ttc = peak_decel = rms_jerk = math.nan
    if subs:
        t = np.concatenate([np.asarray(s["t"], dtype=float) for s in subs])
        dt = float(np.median(np.diff(t))) if len(t) > 1 else SUBSTEP_S
        duration = float(t[-1] - t[0] + dt)  # each sample closes a sub-step of length dt
        min_ttc = float(np.min(np.concatenate([np.asarray(s["ttc"], dtype=float) for s in subs])))
        accel = np.concatenate([np.asarray(s["accel"], dtype=float) for s in subs])
        peak_decel = float(max(0.0, -accel.min()))
        jerk = np.diff(accel) / dt
        rms_jerk = float(np.sqrt(np.mean(jerk**2))) if jerk.size else 0.0
    return EpisodeMetrics(
        episode=episode, seed=seed, reason=reason, episode_return=float(np.sum(rewards)), steps=len(infos),
        crashed=crashed, completed=completed, duration=duration,
        time_to_complete=duration if completed else None, progress=float(last.get("progress", math.nan)),
        min_ttc=min_ttc, peak_decel=peak_decel, rms_jerk=rms_jerk, rewards=tuple(float(r) for r in rewards),
    )


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (nan, nan) when ``n`` is 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _finite_mean(values: Sequence[float]) -> float:
    arr = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    return float(arr.mean()) if arr.size else math.nan


AGGREGATE_KEYS = (
    "episodes", "failed", "avg_return", "std_return", "collision_rate", "collision_ci_low", "collision_ci_high",
    "completion_rate", "completion_ci_low", "completion_ci_high", "mean_time_to_complete", "min_ttc_median",
    "min_ttc_min", "peak_decel_mean", "peak_decel_max", "rms_jerk_mean",
)


OBJECTIVE_KEYS = ("gamma", "avg_discounted_return", "std_discounted_return", "discounted_missing")
"""The keys :func:`aggregate` adds after :data:`AGGREGATE_KEYS`: the return discounted at ``gamma``, what training
maximises, and how many finished episodes were recorded without the per-step rewards it needs."""


def aggregate(episodes: Sequence[EpisodeMetrics], gamma: float | None = None) -> dict[str, Any]:
    """A policy's row of the results table (keys :data:`AGGREGATE_KEYS` and :data:`OBJECTIVE_KEYS`, plus
    ``failures``).

    Rates, returns and physics are over the episodes the simulator finished; ``failed`` counts the others and
    ``failures`` their reasons. Rates carry 95 % Wilson intervals. Undefined values (no episode to average)
    are nan; so is the discounted return where any finished episode lacks its per-step rewards.

    :param gamma: discount per coordinator step of the discounted return; default the default run spec's.
    """
    gamma = RunSpec().gamma if gamma is None else float(gamma)
    ok = [e for e in episodes if not e.failed]
    n = len(ok)
    missing = sum(e.rewards is None for e in ok)
    discounted = np.asarray([e.discounted(gamma) for e in ok], dtype=float)
    known = n > 0 and not missing
    crashes, completions = sum(e.crashed for e in ok), sum(e.completed for e in ok)
    col_lo, col_hi = wilson_interval(crashes, n)
    com_lo, com_hi = wilson_interval(completions, n)
    returns = np.asarray([e.episode_return for e in ok], dtype=float)
    ttc = np.asarray([e.min_ttc for e in ok if not math.isnan(e.min_ttc)], dtype=float)
    decel = [e.peak_decel for e in ok]
    return {
        "episodes": len(episodes),
        "failed": len(episodes) - n,
        "avg_return": float(returns.mean()) if n else math.nan,
        "std_return": float(returns.std()) if n else math.nan,
        "collision_rate": crashes / n if n else math.nan,
        "collision_ci_low": col_lo,
        "collision_ci_high": col_hi,
        "completion_rate": completions / n if n else math.nan,
        "completion_ci_low": com_lo,
        "completion_ci_high": com_hi,
        "mean_time_to_complete": _finite_mean([e.time_to_complete for e in ok if e.completed]),
        "min_ttc_median": float(np.median(ttc)) if ttc.size else math.nan,
        "min_ttc_min": float(ttc.min()) if ttc.size else math.nan,
        "peak_decel_mean": _finite_mean(decel),
        "peak_decel_max": float(np.nanmax(decel)) if any(not math.isnan(d) for d in decel) else math.nan,
        "rms_jerk_mean": _finite_mean([e.rms_jerk for e in ok]),
        "failures": dict(sorted(Counter(e.reason or "unknown" for e in episodes if e.failed).items())),
        "gamma": gamma,
        "avg_discounted_return": float(discounted.mean()) if known else math.nan,
        "std_discounted_return": float(discounted.std()) if known else math.nan,
        "discounted_missing": missing,
    }
