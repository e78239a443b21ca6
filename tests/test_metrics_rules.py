"""SPEC 8's rules against values worked out by hand: the hold's least span and "reached at the end", the area on a
common step grid, the verdict rule's false-positive rate and the seeds an open comparison would need."""

import math

import numpy as np
import pytest

from mpc_bridge.metrics import (
    DEFAULT_REPS,
    bootstrap_reps,
    common_grid,
    common_grid_aucs,
    current_reps,
    excludes_half,
    false_positive_rate,
    first_hold,
    hold_span,
    iqm_interval,
    probability_of_improvement,
    reached_at_end,
    rule_intervals,
    seeds_needed,
)


def test_a_hold_spans_the_last_3_evaluations_or_10_percent_whichever_is_more():
    assert [hold_span(n) for n in (0, 1, 26, 30, 31, 41, 500)] == [3, 3, 3, 3, 4, 5, 50]
    steps = list(range(41))  # 41 evaluations: a hold needs the last 5
    four = [0] * 37 + [9] * 4
    five = [0] * 36 + [9] * 5
    assert math.isnan(first_hold(steps, four, 5)) and reached_at_end(steps, four, 5)
    assert first_hold(steps, five, 5) == 36 and not reached_at_end(steps, five, 5)
    # above at the final evaluation alone: reached at the end, no hold at the final step
    assert math.isnan(first_hold([0, 1, 2, 3], [0, 0, 0, 9], 5)) and reached_at_end([0, 1, 2, 3], [0, 0, 0, 9], 5)
    assert not reached_at_end([0, 1, 2, 3], [9, 9, 9, 0], 5)  # ends below: neither
    assert first_hold([0, 1, 2, 3], [0, 9, 9, 9], 5) == 1  # the last 3 hold
    with pytest.raises(ValueError, match="span"):
        first_hold([0, 1], [9, 9], 5, span=0)


def test_auc_on_the_grid_every_run_covers():
    same = common_grid([[0, 10, 20], [20, 0, 10]])  # the same steps (any order): kept, so the AUC is the plain mean
    np.testing.assert_array_equal(same, [0, 10, 20])
    # run a ends at 300, run b at 200: the grid is 0..200 with b's 5 points; a interpolated there is 0, 5, 10, 15, 20
    a, b = ([0, 100, 200, 300], [0, 10, 20, 30]), ([0, 50, 100, 150, 200], [5, 5, 5, 5, 5])
    aucs, grid = common_grid_aucs([a, b])
    np.testing.assert_allclose(grid, [0, 50, 100, 150, 200])
    assert aucs == pytest.approx([10.0, 5.0])  # a's own mean over its 4 points would be 15
    assert common_grid_aucs([a, a])[0] == pytest.approx([15.0, 15.0])
    # b first evaluated at 100 (a long first episode): the grid starts at a's 0, b holds its first value back to it
    aucs, grid = common_grid_aucs([([0, 100, 200], [0, 10, 20]), ([100, 200, 300], [6, 6, 9])])
    np.testing.assert_allclose(grid, [0, 100, 200])
    assert aucs == pytest.approx([10.0, 6.0])
    with pytest.raises(ValueError, match="at least one"):
        common_grid([[0, 10], []])


def test_the_rule_replayed_on_counts_is_rliables_interval():
    # x = (1, 2) against y = (1.5): a resample of x holds 0, 1 or 2 of the 2 (probability 1/4, 1/2, 1/4), so P is
    # 0, 0.5 or 1 and the 2.5 / 97.5 percentiles are 0 and 1 exactly, for rliable and for the replay alike
    x, y = np.array([1.0, 2.0]), np.array([1.5])
    wins = (x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])
    np.testing.assert_array_equal(rule_intervals(wins, np.ones((1, 2), int), np.ones((1, 1), int)), [[0.0, 1.0]])
    assert probability_of_improvement(x, y)[1:] == (0.0, 1.0)
    # five seeds a side: the two bootstraps agree to their resampling noise
    x, y = np.array([1.0, 4, 6, 9, 2]), np.array([3.0, 5, 7, 0.5, 8])
    wins = (x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])
    ours = rule_intervals(wins, np.ones((1, 5), int), np.ones((1, 5), int))[0]
    np.testing.assert_allclose(ours, probability_of_improvement(x, y)[1:], atol=0.04)
    assert excludes_half(0.51, 0.9) and excludes_half(0.1, 0.49) and not excludes_half(0.5, 0.5)


def test_false_positive_rate_by_hand():
    # one seed a side: P is 0 or 1, its interval a point: every null draw reads a difference
    assert false_positive_rate([1.0], [2.0], sims=200) == 1.0
    # everything tied: P = 0.5 [0.5, 0.5], never a difference
    assert false_positive_rate([3.0, 3.0], [3.0, 3.0], sims=200) == 0.0
    # 2 against 1 with no ties: the lone arm gets the lowest, middle or highest value (1/3 each); lowest or highest
    # give P = 1 or 0 in every resample (a verdict), the middle P in {0, 0.5, 1} with interval [0, 1]: rate 2/3
    assert false_positive_rate([0.0, 5.0], [9.0], sims=1000) == pytest.approx(2 / 3, abs=0.05)
    # the rule reads ranks: without ties the rate depends on the seed counts only, and falls with them
    r3 = false_positive_rate([0.0, 1, 2], [3.0, 4, 5], sims=400)
    assert false_positive_rate([10.0, -4, 7.5], [0.1, 99, 3], sims=400) == r3
    assert r3 > false_positive_rate(np.arange(5.0), np.arange(5.0) + 5, sims=400) > 0.03


def test_seeds_needed_by_hand_and_by_the_normal_approximation():
    assert seeds_needed([2.0, 3.0], [0.0, 1.0]) == 3  # every resample separates: the smallest count tried
    assert math.isinf(seeds_needed([1.0, 1.0], [1.0, 1.0]))  # all tied: null at any budget
    assert math.isinf(seeds_needed([0.0, 2.0], [1.0, 1.0]))  # P = 0.5 exactly: null at any budget
    # x is 1 with probability 2/3 and 0 else, y always 0.5: P-hat is the share of ones, and its interval leaves 0.5
    # with 80% power near n = (1.96 + 0.84)^2 (2/9) / (1/6)^2 = 63 seeds: the grid's 50, 60 or 75
    assert seeds_needed([1.0, 1.0, 0.0], [0.5]) in (50, 60, 75)
    with pytest.raises(ValueError, match="power"):
        seeds_needed([1.0], [0.0], power=1.5)


def test_overlap_rule_false_positive_rate_by_hand():
    from mpc_bridge.metrics import overlap_false_positive_rate

    # one seed a side: each interval is a point, two distinct points never overlap
    assert overlap_false_positive_rate([1.0], [2.0], sims=100, reps=200) == 1.0
    # two seeds a side: an interval over two runs is their range (each end drawn with probability 1/4 > 2.5%), so
    # the intervals are disjoint when one arm holds the two highest values: 2 of the 6 equally likely splits
    assert overlap_false_positive_rate([0.0, 1.0], [2.0, 3.0], sims=600, reps=400) == pytest.approx(1 / 3, abs=0.06)


def test_a_bootstrap_reps_block_sets_the_replications_of_every_interval_inside_it_only():
    x, y = np.array([3.0, 1.0, 4.0, 1.5, 5.0]), np.array([0.5, 2.0, 0.7, 1.2, 0.1])
    assert current_reps() == DEFAULT_REPS == 2000
    with bootstrap_reps(200) as n:
        assert n == current_reps() == 200
        inside = (probability_of_improvement(x, y), iqm_interval({"x": x})["x"],
                  false_positive_rate(x, y, sims=50), seeds_needed(x, y, sims=20))
    assert current_reps() == 2000  # restored, also after the block
    assert inside[0] == probability_of_improvement(x, y, reps=200)
    assert inside[1] == iqm_interval({"x": x}, reps=200)["x"]
    assert inside[2] == false_positive_rate(x, y, sims=50, reps=200)
    assert inside[3] == seeds_needed(x, y, sims=20, reps=100)  # half the block's replications
    assert probability_of_improvement(x, y) == probability_of_improvement(x, y, reps=2000)
    assert iqm_interval({"x": x})["x"][1:] != inside[1][1:]  # the replications reach the interval
    with pytest.raises(ValueError, match="reps"):
        with bootstrap_reps(0):
            pass
