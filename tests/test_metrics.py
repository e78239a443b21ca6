"""The one metrics module (SPEC 8) against hand-computed values, scipy, and the SPEC 10 measured facts."""

import json
import math
from itertools import product
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from mpc_bridge import metrics
from mpc_bridge.metrics import (
    NEVER,
    area_under_curve,
    curve_metrics,
    final_return,
    first_hold,
    first_reach,
    iqm_interval,
    normalised_auc,
    probability_of_improvement,
    seed_summary,
    verdict,
)

CURVES = Path(__file__).resolve().parents[1] / "benchmarks" / "sample_efficiency.jsonl"


def test_spike_is_not_convergence():
    steps = [1, 2, 3, 4, 5, 6]
    returns = [10, 500, 120, 480, 490, 500]
    assert first_reach(steps, returns, 475) == 2
    assert first_hold(steps, returns, 475) == 4  # the last 3 evaluations hold (SPEC 8's least span)
    m = curve_metrics(steps, returns, 475)
    assert m == {"first_reach": 2.0, "first_hold": 4.0, "reached_end": 0.0, "auc": pytest.approx(2100 / 6),
                 "final": 500.0}


def test_never_is_nan_and_curves_are_sorted_first():
    assert math.isnan(NEVER)
    assert math.isnan(first_reach([1, 2], [0, 1], 5))
    assert math.isnan(first_hold([1, 2, 3], [9, 9, 1], 5))  # ends below: does not hold
    assert first_hold([1, 2, 3], [9, math.nan, 9], 5, span=1) == 3  # a failed (nan) evaluation counts as below
    assert math.isnan(first_hold([1, 2, 3], [9, math.nan, 9], 5))  # ... and one evaluation after it is no hold
    assert first_hold([3, 1, 2, 4], [9, 0, 9, 9], 5) == 2
    assert first_hold([0, 10, 20], [5, 5, 5], 5) == 0  # at the threshold counts, from the first evaluation
    assert math.isnan(area_under_curve([])) and math.isnan(final_return([]))
    m = curve_metrics([0, 1], [1.0, 3.0], None)
    assert math.isnan(m["first_hold"]) and math.isnan(m["reached_end"]) and m["auc"] == 2.0 and m["final"] == 3.0


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="equal length"):
        first_reach([1, 2], [1], 0)
    with pytest.raises(ValueError, match="threshold"):
        first_hold([1], [1], math.nan)
    with pytest.raises(ValueError, match="high must exceed low"):
        normalised_auc([1], 0, 0)
    with pytest.raises(ValueError, match="finite"):
        iqm_interval({"a": [1.0, math.nan]})
    with pytest.raises(ValueError, match="reps"):
        iqm_interval({"a": [1.0, 2.0]}, reps=0)
    with pytest.raises(ValueError, match="same number of tasks"):
        probability_of_improvement(np.ones((3, 2)), np.ones((3, 1)))


def test_seed_summary_counts_never_as_later_than_any_step():
    s = seed_summary([4000, NEVER, 5000])
    assert s == {"n": 3, "n_never": 1, "median": 5000.0, "min": 4000.0, "max": 5000.0}
    assert math.isnan(seed_summary([NEVER, NEVER, 1000])["median"])  # most never: no median step
    assert seed_summary([1000, 3000])["median"] == 2000.0
    empty = seed_summary([])
    assert empty["n"] == 0 and math.isnan(empty["median"]) and math.isnan(empty["min"])


def test_iqm_point_is_the_25_percent_trimmed_mean():
    rng = np.random.default_rng(0)
    x = rng.normal(size=20)
    (iqm, lo, hi), = iqm_interval({"x": x}).values()
    assert iqm == pytest.approx(stats.trim_mean(x, 0.25))
    assert lo < iqm < hi
    assert iqm_interval({"x": x}, seed=3) == iqm_interval({"x": x}, seed=3)  # same seed, same interval


def test_probability_of_improvement_is_the_pairwise_win_rate():
    x = np.array([1.0, 3.0, 5.0, 7.0])
    y = np.array([2.0, 4.0, 4.0])
    wins = sum((a > b) + 0.5 * (a == b) for a, b in product(x, y)) / (x.size * y.size)
    p, lo, hi = probability_of_improvement(x, y)
    assert p == pytest.approx(wins)
    assert 0.0 <= lo <= p <= hi <= 1.0
    assert probability_of_improvement(y, y)[0] == 0.5


def test_the_bootstrapped_statistic_is_rliables_probability_of_improvement():
    from rliable import metrics as rm

    from mpc_bridge.metrics import _win_rate

    rng = np.random.default_rng(3)
    for runs_x, runs_y, tasks in [(5, 5, 1), (7, 4, 3), (10, 10, 2)]:
        x = rng.integers(0, 4, size=(runs_x, tasks)).astype(float)  # few values: ties in every task
        y = rng.integers(0, 4, size=(runs_y, tasks)).astype(float) + rng.choice([0.0, 0.5], size=(runs_y, tasks))
        assert _win_rate(x, y) == pytest.approx(rm.probability_of_improvement(x, y), abs=1e-12)


def test_the_bootstrapped_iqm_is_rliables_aggregate_iqm():
    from rliable import metrics as rm

    from mpc_bridge.metrics import _iqm

    rng = np.random.default_rng(4)
    for shape in [(1,), (2,), (3,), (5,), (8, 1), (7, 3), (10, 2)]:
        x = rng.normal(size=shape) * 100.0
        assert _iqm(x) == float(rm.aggregate_iqm(x))
        assert _iqm(np.round(x)) == float(rm.aggregate_iqm(np.round(x)))  # ties


def test_verdict():
    assert verdict(0.1, 0.3, 0.0) == "agrees"
    assert verdict(-0.1, 0.3, 0.0) == "inconclusive"
    assert verdict(-0.3, -0.1, 0.0) == "disagrees"
    assert verdict(0.5, 0.6, 0.7, greater=False) == "agrees"
    with pytest.raises(ValueError, match="low must not exceed high"):
        verdict(1, 0, 0)


@pytest.mark.skipif(not CURVES.exists(), reason="committed sample-efficiency curves not present")
def test_reproduces_the_spec_10_rliable_facts_from_the_committed_curves():
    """SPEC 10 (measured 2026-12-15): IQM of the normalised AUC, Pendulum DDPG 0.764 [0.713, 0.786],
    P(DDPG-MPC N=3 > DDPG) 0.80 [0.44, 1.00]; CartPole DQN 0.690 [0.669, 0.726], P(N=2 > DQN) 0.08 [0.00, 0.36]."""
    runs = [json.loads(line) for line in CURVES.read_text().splitlines() if line.strip()]

    def scores(env, label, low, high):
        return np.array([normalised_auc([v for _, v in r["curve"]], low, high) for r in runs
                         if r["env"] == env and r["label"] == label and r["seed"] >= 100])

    ddpg, n3 = scores("Pendulum-v1", "ours DDPG", -1600, 0), scores("Pendulum-v1", "ours DDPG-MPC N=3", -1600, 0)
    dqn, n2 = scores("CartPole-v1", "ours DQN", 0, 500), scores("CartPole-v1", "ours DQN-MPC N=2", 0, 500)
    iqm = iqm_interval({"ddpg": ddpg, "dqn": dqn})
    assert iqm["ddpg"] == pytest.approx((0.764, 0.713, 0.786), abs=6e-3)
    assert iqm["dqn"] == pytest.approx((0.690, 0.669, 0.726), abs=6e-3)
    # the points are exact; the interval ends of a 5-run bootstrap move by a few hundredths with its seed
    p, lo, hi = probability_of_improvement(n3, ddpg)
    assert p == pytest.approx(0.80) and (lo, hi) == pytest.approx((0.44, 1.00), abs=0.05)
    p, lo, hi = probability_of_improvement(n2, dqn)
    assert p == pytest.approx(0.08) and (lo, hi) == pytest.approx((0.00, 0.36), abs=0.05)


def test_module_imports_without_rliable_loaded():
    # rliable (and its arch/pandas stack) is imported lazily, only by the interval functions
    src = Path(metrics.__file__).read_text()
    assert "\nimport rliable" not in src and "\nfrom rliable" not in src


def test_intervals_leave_the_global_numpy_generator_alone():
    np.random.seed(7)  # noqa: NPY002 (the legacy global generator is what rliable reads)
    expected = np.random.rand()  # noqa: NPY002
    np.random.seed(7)  # noqa: NPY002
    iqm_interval({"x": np.arange(10.0)})
    probability_of_improvement(np.arange(5.0), np.arange(5.0) + 0.5)
    assert np.random.rand() == expected  # noqa: NPY002


def test_threshold_edge_cases_by_hand():
    # reached only at the last evaluation: a reach, and "reached at the end", never a hold (SPEC 8)
    assert first_reach([0, 1, 2], [0, 0, 9], 5) == 2 and math.isnan(first_hold([0, 1, 2], [0, 0, 9], 5))
    assert first_hold([0, 1, 2], [0, 0, 9], 5, span=1) == 2  # the bare rule, without the least span
    # a single point, above / below / exactly at the threshold: too short to hold
    assert math.isnan(first_hold([7], [5], 5)) and first_reach([7], [5], 5) == 7
    assert first_hold([7], [5], 5, span=1) == 7
    assert math.isnan(first_hold([7], [4.999], 5)) and math.isnan(first_reach([7], [4.999], 5))
    # an empty curve never gets there
    assert math.isnan(first_hold([], [], 5)) and math.isnan(first_reach([], [], 5))
    # unsorted x: the curve is read in x order (reach 1 then a dip at 2, held from 3)
    x, y = [3, 1, 2, 4, 5], [9, 9, 0, 9, 9]
    assert first_reach(x, y, 5) == 1 and first_hold(x, y, 5) == 3
    # a nan return never reaches and breaks a hold; a nan step is refused
    assert math.isnan(first_reach([0, 1], [math.nan, math.nan], 5))
    with pytest.raises(ValueError, match="steps must be finite"):
        first_hold([0, math.nan], [9, 9], 5)
    # equal x (two evaluations within one episode on the episode axis): read in the order given, which is the
    # order of evaluation, so the hold starts at the later evaluation's episode count
    assert first_hold([0, 3, 3, 5, 6], [0, 0, 9, 9, 9], 5) == 3
    m = curve_metrics([4, 0, 2], [30.0, 10.0, 20.0], 25)
    # final is the last in x; above at that one alone: reached at the end
    assert math.isnan(m.pop("first_hold")) and m == {"first_reach": 4.0, "reached_end": 1.0, "auc": 20.0, "final": 30.0}


def test_seed_summary_median_is_never_from_half_never_with_an_even_count():
    # the median of an even count averages the two middle runs: with half of them never, that is never
    assert math.isnan(seed_summary([1000, NEVER])["median"])
    assert math.isnan(seed_summary([1000, 2000, NEVER, NEVER])["median"])
    assert seed_summary([1000, 2000, 3000, NEVER])["median"] == 2500.0
    assert seed_summary([1000, 2000, NEVER])["median"] == 2000.0  # odd count: fewer than half never


def test_probability_of_improvement_direction_and_seed():
    worse, better = np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])
    assert probability_of_improvement(better, worse) == (1.0, 1.0, 1.0)  # P(X > Y) with X the first argument
    assert probability_of_improvement(worse, better) == (0.0, 0.0, 0.0)
    x, y = np.array([1.0, 4.0, 6.0, 9.0, 2.0]), np.array([3.0, 5.0, 7.0, 0.5, 8.0])
    assert probability_of_improvement(x, y, seed=5) == probability_of_improvement(x, y, seed=5)


def test_a_methods_interval_does_not_depend_on_the_other_methods():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=20), rng.normal(size=20) + 1.0
    assert iqm_interval({"b": b, "a": a})["a"] == iqm_interval({"a": a})["a"]
