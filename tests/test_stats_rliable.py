"""tools/stats.py's re-implementations of rliable's methods, checked against rliable itself.

rliable is a test dependency only (it brings pandas, seaborn and arch). Point estimates
must agree exactly; bootstrap intervals come from different random streams, so they must
agree to within the bootstrap's own noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from dynarm.tools.stats import iqm, probability_of_improvement, stratified_bootstrap_ci

rly_metrics = pytest.importorskip("rliable.metrics")
rly_library = pytest.importorskip("rliable.library")


@pytest.fixture(params=[0, 1, 2])
def scores(request):
    rng = np.random.default_rng(request.param)
    runs, tasks = int(rng.integers(5, 12)), int(rng.integers(1, 4))
    return rng.normal(size=(runs, tasks)) * rng.uniform(0.5, 3.0, size=tasks) + rng.uniform(-1, 1, size=tasks)


def test_iqm_equals_rliable(scores):
    assert iqm(scores) == pytest.approx(float(rly_metrics.aggregate_iqm(scores)), abs=1e-12)


# rliable hands arch its RandomState through arch's deprecated `random_state` keyword; the
# warning is theirs, not ours, and the seeded stream is the same.
@pytest.mark.filterwarnings("ignore:random_state is deprecated:FutureWarning")
@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_stratified_bootstrap_ci_agrees_with_rliable(scores, statistic):
    func = {"mean": lambda x: np.array([rly_metrics.aggregate_mean(x)]),
            "iqm": lambda x: np.array([rly_metrics.aggregate_iqm(x)])}[statistic]
    points, intervals = rly_library.get_interval_estimates({"x": scores}, func, reps=5000, random_state=np.random.RandomState(0))
    point, lo, hi = stratified_bootstrap_ci(scores, statistic, reps=5000, rng=np.random.default_rng(7))
    assert point == pytest.approx(float(points["x"][0]), abs=1e-12)
    width = float(intervals["x"][1, 0] - intervals["x"][0, 0])
    assert lo == pytest.approx(float(intervals["x"][0, 0]), abs=0.1 * width)
    assert hi == pytest.approx(float(intervals["x"][1, 0]), abs=0.1 * width)


def test_probability_of_improvement_equals_rliable():
    rng = np.random.default_rng(3)
    for _ in range(5):
        m, n = int(rng.integers(3, 9)), int(rng.integers(3, 9))
        x = np.round(rng.normal(0.3, 1, size=(m, 2)), 1)  # rounded: ties occur and count 1/2
        y = np.round(rng.normal(0.0, 1, size=(n, 2)), 1)
        ours, _, _ = probability_of_improvement(x.T, y.T, reps=200)
        assert ours == pytest.approx(float(rly_metrics.probability_of_improvement(x, y)), abs=1e-12)
