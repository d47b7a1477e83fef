"""What a set of evaluation trials scores: the paper's Table 3 columns and the outcome rates with
their Wilson 95 % intervals.

A trial is an episode summary (:mod:`dynarm.rollout`, or a recorded ``/eval/episode`` row) with
``success``, ``collision``, ``timeout``, ``return`` and ``length``. :mod:`dynarm.evaluate` writes
these numbers to a run's ``eval/results.json`` and suite files, and the analysis
(``dynarm.tools.stats.run_stats``) computes a recorded run's from its trials with the same
function, so the two never disagree.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping

OUTCOMES = ("success", "collision", "timeout")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (scipy's implementation); (nan, nan) for n = 0."""
    if n <= 0:
        return (math.nan, math.nan)
    import scipy.stats  # (imported here: a second or so, and only evaluations need it)

    ci = scipy.stats.binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def table3(trials: Iterable[Mapping]) -> dict:
    """The paper's Table 3 columns over all trials — ``avg_reward``, ``reward_var``, ``avg_steps``,
    ``step_var``, population variances (ddof = 0) — the same over the successful trials only
    (``*_success``; None without a success), and the success, collision and timeout rates in %
    (``*_pct``) with Wilson 95 % intervals (``*_ci``, [lo, hi] in %). A return or length that is
    missing (None: a non-finite value, recorded as null) is left out of its column."""
    trials = list(trials)
    k = len(trials)
    out: dict = {}
    for outcome in OUTCOMES:
        hits = sum(bool(t[outcome]) for t in trials)
        out[f"{outcome}_pct"] = 100.0 * hits / k
        out[f"{outcome}_ci"] = [100.0 * v for v in wilson_interval(hits, k)]
    for suffix, chosen in (("", trials), ("_success", [t for t in trials if t["success"]])):
        ret = [t["return"] for t in chosen if t["return"] is not None]
        steps = [t["length"] for t in chosen if t["length"] is not None]
        out[f"avg_reward{suffix}"] = statistics.fmean(ret) if ret else None
        out[f"reward_var{suffix}"] = statistics.pvariance(ret) if ret else None
        out[f"avg_steps{suffix}"] = statistics.fmean(steps) if steps else None
        out[f"step_var{suffix}"] = statistics.pvariance(steps) if steps else None
    return out
