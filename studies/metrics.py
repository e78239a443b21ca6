"""Learning-curve metrics of the study protocol (SPEC section 8).

Evaluations swing, so a lone spike over the threshold is not convergence: next to the first evaluation
that reaches the threshold, report the first step after which it *holds*, the mean evaluation return over
the run (area under the curve) and the final return.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["first_reach", "first_hold", "area_under_curve", "curve_metrics"]


def _curve(steps: Sequence[float], returns: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    steps = np.asarray(steps, dtype=float)
    returns = np.asarray(returns, dtype=float)
    if steps.shape != returns.shape or steps.ndim != 1:
        raise ValueError(f"steps and returns must be 1-D of equal length, got {steps.shape} and {returns.shape}")
    order = np.argsort(steps, kind="stable")
    return steps[order], returns[order]


def first_reach(steps: Sequence[float], returns: Sequence[float], threshold: float) -> float:
    """Step of the first evaluation with return >= ``threshold`` (``nan`` if never).

    Parameters
    ----------
    steps : sequence of float
        Evaluation points (env steps or episodes).
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The return to reach.

    Returns
    -------
    float
        The first step reaching the threshold, or ``nan``.
    """
    s, r = _curve(steps, returns)
    hit = np.flatnonzero(r >= threshold)
    return float(s[hit[0]]) if hit.size else float("nan")


def first_hold(steps: Sequence[float], returns: Sequence[float], threshold: float) -> float:
    """First evaluation step from which every later evaluation is >= ``threshold`` (``nan`` if none).

    Parameters
    ----------
    steps : sequence of float
        Evaluation points.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The return that must hold to the end of the run.

    Returns
    -------
    float
        The step after which the threshold holds, or ``nan`` if the last evaluation is below it.
    """
    s, r = _curve(steps, returns)
    below = np.flatnonzero(r < threshold)
    if not r.size or (below.size and below[-1] == r.size - 1):
        return float("nan")
    return float(s[below[-1] + 1]) if below.size else float(s[0])


def area_under_curve(returns: Sequence[float]) -> float:
    """Mean evaluation return over the run (the area under the curve per evaluation point)."""
    r = np.asarray(returns, dtype=float)
    return float(np.mean(r)) if r.size else float("nan")


def curve_metrics(steps: Sequence[float], returns: Sequence[float], threshold: float) -> dict[str, float]:
    """All protocol metrics of one learning curve.

    Parameters
    ----------
    steps : sequence of float
        Evaluation points.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The environment's success threshold.

    Returns
    -------
    dict
        ``first_reach``, ``first_hold``, ``auc`` and ``final`` (the last evaluation's return).
    """
    s, r = _curve(steps, returns)
    return {
        "first_reach": first_reach(s, r, threshold),
        "first_hold": first_hold(s, r, threshold),
        "auc": area_under_curve(r),
        "final": float(r[-1]) if r.size else float("nan"),
    }
