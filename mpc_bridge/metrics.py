"""The one metrics module of the study protocol (SPEC section 8).

Every benchmark, study, notebook and README number comes from here.

Per run (one evaluation curve ``steps -> mean evaluation return``):

- :func:`first_reach`: the first evaluation at or above the threshold (a lone spike counts);
- :func:`first_hold` (the headline): the first evaluation step after which every later evaluation stays at
  or above the threshold;
- :func:`area_under_curve`: the mean evaluation return over the run (evaluations on a fixed grid, so this is
  the area under the curve per evaluation point);
- :func:`final_return`: the last evaluation's return.

"Never" has one convention: :data:`NEVER` (``nan``) per run. Across seeds, :func:`seed_summary` gives the
median with its range over the runs that got there, plus how many never did; the median is "never" (``nan``)
when at least half of the runs never did (with an even count the median then lies between a step and never),
since then no median step exists.

Across seeds with intervals: :func:`iqm_interval` (interquartile mean with a 95% stratified bootstrap
interval) and :func:`probability_of_improvement`, both computed by ``rliable`` (Agarwal et al. 2021), never
hand-written. Scores for them are usually :func:`normalised_auc`. A claim whose interval straddles it is
inconclusive: :func:`verdict` says so.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc_bridge.checks import check_positive

__all__ = [
    "NEVER",
    "first_reach",
    "first_hold",
    "area_under_curve",
    "final_return",
    "curve_metrics",
    "normalised_auc",
    "seed_summary",
    "iqm_interval",
    "probability_of_improvement",
    "verdict",
]

NEVER = math.nan
"""What :func:`first_reach` and :func:`first_hold` return for a run that never got there."""

DEFAULT_REPS = 2000
"""Bootstrap replications of the intervals (rliable's default is 50 000; 2000 keeps reports fast and the
interval ends stable to about 0.01 on five seeds)."""


def _curve(steps: Sequence[float], returns: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(steps, dtype=float)
    r = np.asarray(returns, dtype=float)
    if s.shape != r.shape or s.ndim != 1:
        raise ValueError(f"steps and returns must be 1-D of equal length, got shapes {s.shape} and {r.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("steps must be finite")
    order = np.argsort(s, kind="stable")
    return s[order], r[order]


def _threshold(threshold: float) -> float:
    t = float(threshold)
    if math.isnan(t):
        raise ValueError("threshold must be a number, got nan (does the env define one? see env_spec(id).threshold)")
    return t


def first_reach(steps: Sequence[float], returns: Sequence[float], threshold: float) -> float:
    """Step of the first evaluation with return >= ``threshold``.

    Parameters
    ----------
    steps : sequence of float
        Evaluation points (env steps or episodes); need not be sorted.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The return to reach.

    Returns
    -------
    float
        The first step reaching the threshold, or :data:`NEVER`.
    """
    s, r = _curve(steps, returns)
    hit = np.flatnonzero(r >= _threshold(threshold))
    return float(s[hit[0]]) if hit.size else NEVER


def first_hold(steps: Sequence[float], returns: Sequence[float], threshold: float) -> float:
    """First evaluation step from which every later evaluation is >= ``threshold``.

    Parameters
    ----------
    steps : sequence of float
        Evaluation points; need not be sorted.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The return that must hold to the end of the run.

    Returns
    -------
    float
        The step after which the threshold holds, or :data:`NEVER` if the last evaluation is below it.
    """
    s, r = _curve(steps, returns)
    below = np.flatnonzero(~(r >= _threshold(threshold)))  # nan counts as below
    if not r.size or (below.size and below[-1] == r.size - 1):
        return NEVER
    return float(s[below[-1] + 1]) if below.size else float(s[0])


def area_under_curve(returns: Sequence[float]) -> float:
    """Mean evaluation return over the run (area under the curve per evaluation point).

    Parameters
    ----------
    returns : sequence of float
        Mean evaluation return at each evaluation point of a fixed grid.

    Returns
    -------
    float
        The mean, or ``nan`` for an empty curve.
    """
    r = np.asarray(returns, dtype=float)
    return float(np.mean(r)) if r.size else math.nan


def final_return(returns: Sequence[float]) -> float:
    """The last evaluation's return (``nan`` for an empty curve).

    Parameters
    ----------
    returns : sequence of float
        Mean evaluation returns in evaluation order.
    """
    r = np.asarray(returns, dtype=float)
    return float(r[-1]) if r.size else math.nan


def curve_metrics(steps: Sequence[float], returns: Sequence[float], threshold: float | None) -> dict[str, float]:
    """All protocol metrics of one learning curve.

    Parameters
    ----------
    steps : sequence of float
        Evaluation points.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float or None
        The environment's success threshold; ``None``: the threshold metrics are ``nan``.

    Returns
    -------
    dict
        ``first_reach``, ``first_hold``, ``auc`` and ``final``.
    """
    s, r = _curve(steps, returns)
    none = threshold is None
    return {
        "first_reach": math.nan if none else first_reach(s, r, threshold),
        "first_hold": math.nan if none else first_hold(s, r, threshold),
        "auc": area_under_curve(r),
        "final": final_return(r),
    }


def normalised_auc(returns: Sequence[float], low: float, high: float) -> float:
    """Area under the curve scaled so that ``low`` maps to 0 and ``high`` to 1 (rliable's score).

    Parameters
    ----------
    returns : sequence of float
        Mean evaluation returns of one run.
    low, high : float
        Returns that map to 0 and 1 (e.g. Pendulum-v1 -1600 and 0, CartPole-v1 0 and 500).

    Returns
    -------
    float
        ``(auc - low) / (high - low)``.
    """
    if not float(high) > float(low):
        raise ValueError(f"high must exceed low, got low={low} and high={high}")
    return (area_under_curve(returns) - float(low)) / (float(high) - float(low))


def seed_summary(values: Sequence[float]) -> dict[str, Any]:
    """Median and range across seeds of a per-run metric whose "never" is ``nan``.

    Parameters
    ----------
    values : sequence of float
        One value per seed (``nan`` for a run that never reached / held).

    Returns
    -------
    dict
        ``n`` (runs), ``n_never``, ``median`` (over all runs, "never" counting as later than any step: ``nan``
        when at least half never got there, e.g. 1 of 2 or 2 of 4, since the median of an even count averages
        a step with never), ``min`` and ``max`` (over the runs that got there; ``nan`` if none did).
    """
    v = np.asarray(values, dtype=float).ravel()
    got = v[~np.isnan(v)]
    never = int(v.size - got.size)
    if v.size == 0:
        median = math.nan
    else:
        ranked = np.sort(np.where(np.isnan(v), np.inf, v))
        median = float(np.median(ranked))
        if not math.isfinite(median):
            median = math.nan
    return {
        "n": int(v.size),
        "n_never": never,
        "median": median,
        "min": float(got.min()) if got.size else math.nan,
        "max": float(got.max()) if got.size else math.nan,
    }


def _scores(name: str, scores: Any) -> np.ndarray:
    a = np.asarray(scores, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] < 1:
        raise ValueError(f"scores of {name!r} must be (runs,) or (runs, tasks), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"scores of {name!r} must be finite (use normalised_auc, not a threshold step)")
    return a


def _rng(seed: int) -> np.random.RandomState:
    return np.random.RandomState(int(seed))


def _bootstrap(data: Mapping[str, Any], func: Any, reps: int, seed: int) -> tuple[dict, dict]:
    """rliable's stratified bootstrap (percentile, 95%), quiet about its ``arch`` back end's deprecations."""
    import warnings

    from rliable import library as rly

    check_positive("reps", reps, integer=True)
    # rliable's StratifiedBootstrap draws its indices from the process-wide numpy generator (it ignores
    # random_state), so seed that generator for the call and give its state back afterwards.
    saved = np.random.get_state()  # noqa: NPY002 (rliable reads the legacy global generator)
    np.random.seed(int(seed) % 2**32)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch: "random_state is deprecated"
            return rly.get_interval_estimates(data, func, reps=int(reps), random_state=_rng(seed))
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def _iqm(x: np.ndarray) -> float:
    """rliable's ``metrics.aggregate_iqm``, bit for bit: scipy's ``trim_mean(x, 0.25, axis=None)`` without the
    ~0.3 ms its argument handling costs per call, which the 2000 replications of a bootstrap paid per method."""
    a = np.ravel(x)
    cut = int(0.25 * a.size)
    return float(np.mean(np.partition(a, (cut, a.size - cut - 1))[cut:a.size - cut]))


def iqm_interval(
    scores: Mapping[str, Any], *, reps: int = DEFAULT_REPS, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """Interquartile mean per method with a 95% stratified bootstrap interval (rliable).

    Parameters
    ----------
    scores : mapping
        ``method -> (runs,)`` or ``(runs, tasks)`` array of finite scores (e.g. :func:`normalised_auc`).
    reps : int, default 2000
        Bootstrap replications.
    seed : int, default 0
        Seed of the bootstrap (same seed, same interval). Each method is resampled in its own bootstrap from
        this seed, so a method's interval depends on its scores only, never on the other methods of the call.

    Returns
    -------
    dict
        ``method -> (iqm, low, high)``.
    """
    data = {k: _scores(k, v) for k, v in scores.items()}
    if not data:
        return {}
    out = {}
    for k, v in data.items():  # one bootstrap per method, each from ``seed``: an interval depends on its data only
        point, interval = _bootstrap({k: v}, lambda x: np.array([_iqm(x)]), reps, seed)
        out[k] = (float(point[k][0]), float(interval[k][0, 0]), float(interval[k][1, 0]))
    return out


def _win_rate(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` of ``(runs, tasks)`` scores, computed for all pairs at once.

    Per task the Mann-Whitney U of X over Y divided by ``n_x * n_y`` (pairs won, ties counting a half), then the
    mean over tasks: the very statistic rliable gets from one ``scipy.stats.mannwhitneyu`` call per task, without
    that call's ~1 ms of overhead, which the 2000 replications of a bootstrap paid per comparison.
    """
    above = x[:, None, :] > y[None, :, :]
    tied = x[:, None, :] == y[None, :, :]
    return float(np.mean(np.mean(above + 0.5 * tied, axis=(0, 1))))


def probability_of_improvement(
    x: Any, y: Any, *, reps: int = DEFAULT_REPS, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y) of one method's runs over another's, with a 95% stratified bootstrap interval (rliable).

    Parameters
    ----------
    x, y : array_like
        ``(runs,)`` or ``(runs, tasks)`` finite scores of methods X and Y (same number of tasks).
    reps : int, default 2000
        Bootstrap replications.
    seed : int, default 0
        Seed of the bootstrap.

    Returns
    -------
    tuple of float
        ``(p, low, high)``; 0.5 is a tie.
    """
    a, b = _scores("x", x), _scores("y", y)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks, got {a.shape[1]} and {b.shape[1]}")
    point, interval = _bootstrap({"xy": [a, b]}, lambda s, t: np.array([_win_rate(s, t)]), reps, seed)
    return float(point["xy"][0]), float(interval["xy"][0, 0]), float(interval["xy"][1, 0])


def verdict(low: float, high: float, claim: float, *, greater: bool = True) -> str:
    """``"agrees"``, ``"disagrees"`` or ``"inconclusive"`` for a claim against an interval.

    Parameters
    ----------
    low, high : float
        The interval of the measured quantity.
    claim : float
        The value the claim says it exceeds (``greater=True``) or stays under (``greater=False``).
    greater : bool, default True
        Direction of the claim.

    Returns
    -------
    str
        "agrees" when the whole interval is on the claim's side, "disagrees" when the whole interval is on
        the other side (or touches the claim), "inconclusive" when it straddles it.
    """
    lo, hi = float(low), float(high)
    if lo > hi:
        raise ValueError(f"low must not exceed high, got {lo} > {hi}")
    if greater:
        return "agrees" if lo > claim else ("disagrees" if hi <= claim else "inconclusive")
    return "agrees" if hi < claim else ("disagrees" if lo >= claim else "inconclusive")
