"""Table 3's intervals and the bootstrap's level against numbers fixed outside the code: the
Wilson score interval written out by hand (z = 1.959964 for 95 %), and the percentile
bootstrap's width against the normal approximation it converges to."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynarm.tools.stats import stratified_bootstrap_ci
from dynarm.trial_stats import table3


def _trials(successes: int, collisions: int, timeouts: int) -> list[dict]:
    out = []
    for outcome, k in (("success", successes), ("collision", collisions), ("timeout", timeouts)):
        out += [{"return": 1.0, "length": 10, "success": outcome == "success", "collision": outcome == "collision",
                 "timeout": outcome == "timeout"} for _ in range(k)]
    return out


# (successes, trials) -> Wilson 95 % interval in %, from
# (p + z^2/2n)/(1 + z^2/n) -+ z sqrt(p(1-p)/n + z^2/4n^2)/(1 + z^2/n), z = 1.959963984540054.
# (Clopper-Pearson would give 6.7586-93.2414 for 2 of 4 and 94.8553-98.1601 for 484 of 500.)
WILSON = {(2, 4): (15.003899, 84.996101), (484, 500): (94.865513, 98.020849), (0, 500): (0.0, 0.762434),
          (1, 3): (6.149194, 79.234040)}


@pytest.mark.parametrize("k,n", list(WILSON))
def test_table3_success_interval_is_wilsons(k, n):
    r = table3(_trials(k, n - k, 0))
    assert r["success_pct"] == pytest.approx(100 * k / n)
    assert r["success_ci"] == pytest.approx(WILSON[(k, n)], abs=1e-5)
    # the collision rate is the complement here: its interval mirrors the success one
    assert r["collision_ci"] == pytest.approx([100 - WILSON[(k, n)][1], 100 - WILSON[(k, n)][0]], abs=1e-5)


def test_table3_timeout_interval_is_wilsons():
    r = table3(_trials(482, 16, 2))
    lo, hi = r["timeout_ci"]
    assert (lo, hi) == pytest.approx((0.109763, 1.446572), abs=1e-5)  # 2 of 500 by the formula above


def test_bootstrap_interval_is_95_percent():
    """For the mean of n = 400 scores the percentile bootstrap's 95 % interval is close to
    mean -+ 1.96 s / sqrt(n); a 90 % interval would be 16 % narrower (1.645 instead of 1.96)."""
    scores = np.random.default_rng(3).normal(0.0, 1.0, 400)
    point, lo, hi = stratified_bootstrap_ci(scores, "mean", reps=20000, rng=np.random.default_rng(11))
    half = 1.959964 * scores.std() / math.sqrt(len(scores))
    assert point == pytest.approx(scores.mean())
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.04)
    assert (lo + hi) / 2 == pytest.approx(point, abs=0.1 * half)
