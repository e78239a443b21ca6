import math

import pytest

from studies.metrics import curve_metrics, first_hold, first_reach


def test_spike_is_not_convergence():
    steps = [1, 2, 3, 4, 5, 6]
    returns = [10, 500, 120, 480, 490, 500]
    assert first_reach(steps, returns, 475) == 2
    assert first_hold(steps, returns, 475) == 4
    m = curve_metrics(steps, returns, 475)
    assert m["auc"] == pytest.approx(sum(returns) / 6)
    assert m["final"] == 500


def test_never_and_unsorted():
    assert math.isnan(first_reach([1, 2], [0, 1], 5))
    assert math.isnan(first_hold([1, 2, 3], [9, 9, 1], 5))  # ends below: does not hold
    assert first_hold([3, 1, 2], [9, 0, 9], 5) == 2  # sorted by step first
    with pytest.raises(ValueError, match="equal length"):
        first_reach([1, 2], [1], 0)
