"""The one metrics module of the study protocol (SPEC section 8).

Every benchmark, study, notebook and README number comes from here.

Per run (one evaluation curve ``steps -> mean evaluation return``):

- :func:`first_reach`: the first evaluation at or above the threshold (a lone spike counts);
- :func:`first_hold` (the headline): the first evaluation step after which every later evaluation stays at
  or above the threshold, a stretch of at least :func:`hold_span` evaluations (the last 3, or 10% of the run's
  evaluations, whichever is more); a run above the threshold for a shorter stretch at its end is
  :func:`reached_at_end`, counted apart, never a hold;
- :func:`area_under_curve`: the mean evaluation return over the run (evaluations on a fixed grid, so this is
  the area under the curve per evaluation point); runs of one comparison that evaluate at different env steps
  (episode budgets) are compared on :func:`common_grid`, the grid they share up to the shortest run's end
  (:func:`common_grid_aucs`);
- :func:`final_return`: the last evaluation's return.

"Never" has one convention: :data:`NEVER` (``nan``) per run. Across seeds, :func:`seed_summary` gives the
median with its range over the runs that got there, plus how many never did; the median is "never" (``nan``)
when at least half of the runs never did (with an even count the median then lies between a step and never),
since then no median step exists.

Across seeds with intervals: :func:`iqm_interval` (interquartile mean with a 95% stratified bootstrap
interval) and :func:`probability_of_improvement`, both computed by ``rliable`` (Agarwal et al. 2021), never
hand-written. Scores for them are usually :func:`normalised_auc`. A claim whose interval straddles it is
inconclusive: :func:`verdict` says so.

Chance and power of that verdict rule ("the 95% interval of P(improvement) excludes 0.5"), by simulation on
the per-seed values of a comparison: :func:`false_positive_rate` (both arms from one distribution: the pooled
values permuted between the arms) and :func:`seeds_needed` (the seeds a side at which the observed per-seed
values, resampled, would separate with 80% power). Both replay the rule itself, the stratified percentile
bootstrap of the pairwise win rate, on counts of the values drawn (:func:`rule_intervals`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

import numpy as np

from mpc_bridge.checks import check_positive

__all__ = [
    "NEVER",
    "first_reach",
    "first_hold",
    "hold_span",
    "reached_at_end",
    "area_under_curve",
    "common_grid",
    "common_grid_aucs",
    "final_return",
    "curve_metrics",
    "normalised_auc",
    "seed_summary",
    "iqm_interval",
    "probability_of_improvement",
    "verdict",
    "excludes_half",
    "rule_intervals",
    "false_positive_rate",
    "seeds_needed",
    "overlap_false_positive_rate",
    "SEED_GRID",
    "DEFAULT_REPS",
    "QUICK_REPS",
    "MIN_VERDICT_SEEDS",
    "current_reps",
    "bootstrap_reps",
]

NEVER = math.nan
"""What :func:`first_reach` and :func:`first_hold` return for a run that never got there."""

DEFAULT_REPS = 2000
"""Bootstrap replications of the intervals (rliable's default is 50 000; 2000 keeps reports fast and the
interval ends stable to about 0.01 on five seeds). :func:`bootstrap_reps` changes it for a block of code."""

MIN_VERDICT_SEEDS = 3
"""Fewest seeds a side for a verdict: with one or two, the bootstrap interval of P(X > Y) is degenerate (one seed
against one: always [0, 0], [0.5, 0.5] or [1, 1], a 100% false-positive rate), so a table says "too few seeds"."""

QUICK_REPS = 200
"""Bootstrap replications of a quick preset's report (a smoke test of the pipeline, never results: its interval
ends move by about 0.03 from one bootstrap seed to the next; the report's first line says so)."""

_REPS: ContextVar[int] = ContextVar("bootstrap_reps", default=DEFAULT_REPS)


def current_reps() -> int:
    """The bootstrap replications that an interval of this module computes when its ``reps`` is not given:
    :data:`DEFAULT_REPS`, or what the innermost :func:`bootstrap_reps` block set.

    Returns
    -------
    int
        The replications.
    """
    return _REPS.get()


@contextmanager
def bootstrap_reps(reps: int) -> Iterator[int]:
    """Within the block, every interval of this module whose ``reps`` is not given uses ``reps`` replications
    (a study's quick preset reports with :data:`QUICK_REPS`).

    Parameters
    ----------
    reps : int
        Bootstrap replications (positive).

    Yields
    ------
    int
        ``reps``.

    Examples
    --------
    >>> from mpc_bridge.metrics import bootstrap_reps, current_reps
    >>> with bootstrap_reps(200):
    ...     current_reps()
    200
    >>> current_reps()
    2000
    """
    token = _REPS.set(int(check_positive("reps", reps, integer=True)))
    try:
        yield int(reps)
    finally:
        _REPS.reset(token)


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


HOLD_MIN_EVALS = 3
"""A hold spans at least this many evaluations (SPEC 8), or :data:`HOLD_MIN_FRACTION` of the run's, if more."""
HOLD_MIN_FRACTION = 10
"""... or one in this many of the run's evaluations (10%), rounded up, whichever is more."""


def hold_span(n_evals: int) -> int:
    """The fewest evaluations a hold must span in a run of ``n_evals`` evaluations: max(3, ceil(10% of them)).

    Parameters
    ----------
    n_evals : int
        The run's evaluation count.

    Returns
    -------
    int
        E.g. 3 for 26 evaluations, 5 for 41, 50 for 500.
    """
    n = int(n_evals)
    if n < 0:
        raise ValueError(f"n_evals must be >= 0, got {n_evals}")
    return max(HOLD_MIN_EVALS, -(-n // HOLD_MIN_FRACTION))


def _final_stretch(steps: Sequence[float], returns: Sequence[float], threshold: float) -> tuple[np.ndarray, int]:
    """The sorted steps and the index where the final stretch at or above the threshold starts (``len``: none)."""
    s, r = _curve(steps, returns)
    below = np.flatnonzero(~(r >= _threshold(threshold)))  # nan counts as below
    return s, int(below[-1] + 1) if below.size else 0


def first_hold(steps: Sequence[float], returns: Sequence[float], threshold: float, *,
               span: int | None = None) -> float:
    """First evaluation step from which every later evaluation is >= ``threshold``, over at least ``span`` of them.

    Parameters
    ----------
    steps : sequence of float
        Evaluation points; need not be sorted.
    returns : sequence of float
        Mean evaluation return at each point.
    threshold : float
        The return that must hold to the end of the run.
    span : int, optional
        The fewest evaluations the hold must span; default :func:`hold_span` of the run's evaluation count (SPEC
        8: the last 3 evaluations, or 10% of them). ``span=1`` is the bare "every later evaluation" rule.

    Returns
    -------
    float
        The step after which the threshold holds, or :data:`NEVER` if the last evaluation is below it or the
        final stretch above it is shorter than ``span`` (that run is :func:`reached_at_end`).
    """
    s, start = _final_stretch(steps, returns, threshold)
    need = hold_span(s.size) if span is None else int(check_positive("span", span, integer=True))
    return float(s[start]) if s.size - start >= need else NEVER


def reached_at_end(steps: Sequence[float], returns: Sequence[float], threshold: float, *,
                   span: int | None = None) -> bool:
    """Whether a run ends at or above ``threshold`` without holding it: its final stretch above the threshold
    is shorter than the hold's span (e.g. above at its final evaluation alone). Counted apart from holds.

    Parameters
    ----------
    steps, returns : sequence of float
        The evaluation curve (as :func:`first_hold`).
    threshold : float
        The threshold.
    span : int, optional
        As :func:`first_hold`.

    Returns
    -------
    bool
    """
    s, start = _final_stretch(steps, returns, threshold)
    return bool(start < s.size) and math.isnan(first_hold(steps, returns, threshold, span=span))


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
        ``first_reach``, ``first_hold``, ``reached_end`` (1.0 when :func:`reached_at_end`, else 0.0; ``nan``
        without a threshold), ``auc`` and ``final``.
    """
    s, r = _curve(steps, returns)
    none = threshold is None
    return {
        "first_reach": math.nan if none else first_reach(s, r, threshold),
        "first_hold": math.nan if none else first_hold(s, r, threshold),
        "reached_end": math.nan if none else float(reached_at_end(s, r, threshold)),
        "auc": area_under_curve(r),
        "final": final_return(r),
    }


def common_grid(steps: Sequence[Sequence[float]]) -> np.ndarray:
    """The env-step grid that every run of a comparison covers, for areas under their curves on equal terms.

    Runs evaluated at the same steps keep them. Otherwise (runs budgeted in episodes end at different steps)
    the grid runs from the earliest first evaluation to the earliest last one (the shortest run's end), evenly
    spaced, with as many points as the run with the most evaluations in that range (a run first evaluated later,
    e.g. after a long first episode, holds its first evaluation back to the grid's start).

    Parameters
    ----------
    steps : sequence of sequences of float
        Per run, its evaluation steps.

    Returns
    -------
    numpy.ndarray
        The grid, increasing.
    """
    runs = [np.sort(np.asarray(s, dtype=float).ravel()) for s in steps]
    if not runs or any(r.size == 0 or not np.all(np.isfinite(r)) for r in runs):
        raise ValueError("steps: every run needs at least one finite evaluation step")
    if all(r.shape == runs[0].shape and np.array_equal(r, runs[0]) for r in runs):
        return runs[0]
    start, end = min(r[0] for r in runs), min(r[-1] for r in runs)
    points = max(int(np.sum((r >= start) & (r <= end))) for r in runs)
    return np.linspace(start, end, max(points, 1 if start == end else 2))


def common_grid_aucs(curves: Sequence[tuple[Sequence[float], Sequence[float]]]) -> tuple[list[float], np.ndarray]:
    """Each run's area under the curve on the comparison's :func:`common_grid` (its curve linearly interpolated).

    Parameters
    ----------
    curves : sequence of (steps, returns)
        Per run, its evaluation steps and mean evaluation returns.

    Returns
    -------
    aucs : list of float
        Per run, the mean of its interpolated returns over the grid (its plain :func:`area_under_curve` when
        every run evaluated at the same steps).
    grid : numpy.ndarray
        The grid.
    """
    sorted_ = [_curve(s, r) for s, r in curves]
    grid = common_grid([s for s, _ in sorted_])
    return [float(np.mean(np.interp(grid, s, r))) for s, r in sorted_], grid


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


def _bootstrap(data: Mapping[str, Any], func: Any, reps: int | None, seed: int) -> tuple[dict, dict]:
    """rliable's stratified bootstrap (percentile, 95%), quiet about its ``arch`` back end's deprecations."""
    import warnings

    from rliable import library as rly

    reps = current_reps() if reps is None else reps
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
    scores: Mapping[str, Any], *, reps: int | None = None, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """Interquartile mean per method with a 95% stratified bootstrap interval (rliable).

    Parameters
    ----------
    scores : mapping
        ``method -> (runs,)`` or ``(runs, tasks)`` array of finite scores (e.g. :func:`normalised_auc`).
    reps : int, optional
        Bootstrap replications (default :func:`current_reps`: :data:`DEFAULT_REPS` = 2000 unless a
        :func:`bootstrap_reps` block says otherwise).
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
    x: Any, y: Any, *, reps: int | None = None, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y) of one method's runs over another's, with a 95% stratified bootstrap interval (rliable).

    Parameters
    ----------
    x, y : array_like
        ``(runs,)`` or ``(runs, tasks)`` finite scores of methods X and Y (same number of tasks).
    reps : int, optional
        Bootstrap replications (default :func:`current_reps`: :data:`DEFAULT_REPS` = 2000 unless a
        :func:`bootstrap_reps` block says otherwise).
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



def excludes_half(low: float, high: float) -> bool:
    """Whether an interval of P(improvement) excludes 0.5 strictly: a difference detected (a chance verdict when
    there is none). An interval touching 0.5 (e.g. ``[0.5, 0.5]`` of tied scores) detects none.

    Parameters
    ----------
    low, high : float
        The interval.
    """
    return bool(low > 0.5 or high < 0.5)


SEED_GRID = (3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 75, 100, 150, 200, 300, 500, 1000)
"""Seeds a side at which :func:`seeds_needed` tries the rule (the answer is the smallest that reaches the power)."""


def _resample(rng: np.random.Generator, counts: np.ndarray, reps: int) -> np.ndarray:
    """``reps`` resamples with replacement of each data set's runs, as counts per value: ``(sims, reps, k)``."""
    left = np.repeat(counts.sum(axis=1)[:, None], int(reps), axis=1)  # draws still to place, (sims, reps)
    mass = counts.sum(axis=1).astype(float)[:, None]  # the weight of the values not yet placed
    out = np.zeros((counts.shape[0], int(reps), counts.shape[1]), dtype=np.int64)
    for i in range(counts.shape[1] - 1):  # a multinomial as a chain of binomials, one vectorised call a value
        p = np.divide(counts[:, i:i + 1], mass, out=np.zeros_like(mass), where=mass > 0)
        out[:, :, i] = rng.binomial(left, np.clip(p, 0.0, 1.0))
        left = left - out[:, :, i]
        mass = mass - counts[:, i:i + 1]
    out[:, :, -1] = left
    return out


def rule_intervals(wins: np.ndarray, x_counts: np.ndarray, y_counts: np.ndarray, *, reps: int | None = None,
                   seed: int = 0) -> np.ndarray:
    """The 95% percentile-bootstrap interval of P(X > Y) (the :func:`probability_of_improvement` rule) of many
    data sets at once, each given as counts of runs on a few values.

    A data set is ``x_counts[s] @ values_x`` runs of X and likewise of Y; ``wins[s, i, j]`` is 1 when X's value
    ``i`` beats Y's value ``j``, 0.5 on a tie, 0 else. Each replication resamples each side's runs with
    replacement (stratified by method, as rliable's bootstrap does) and takes the pairwise win rate; the interval
    is the 2.5 and 97.5 percentiles of the replications (linear interpolation, as ``arch``'s).

    Parameters
    ----------
    wins : numpy.ndarray
        ``(sims, kx, ky)`` or ``(kx, ky)`` (shared by every data set).
    x_counts, y_counts : numpy.ndarray
        ``(sims, kx)`` and ``(sims, ky)`` non-negative integer counts, each row summing to its side's run count.
    reps : int, optional
        Bootstrap replications (default :func:`current_reps`: :data:`DEFAULT_REPS` = 2000 unless a
        :func:`bootstrap_reps` block says otherwise).
    seed : int, default 0
        Seed of the resampling.

    Returns
    -------
    numpy.ndarray
        ``(sims, 2)``: low and high per data set.
    """
    reps = current_reps() if reps is None else reps
    check_positive("reps", reps, integer=True)
    cx, cy = np.asarray(x_counts), np.asarray(y_counts)
    w = np.asarray(wins, dtype=float)
    if cx.ndim != 2 or cy.ndim != 2 or cx.shape[0] != cy.shape[0] or w.shape[-2:] != (cx.shape[1], cy.shape[1]):
        raise ValueError(f"wins (sims, kx, ky) must match x_counts (sims, kx) and y_counts (sims, ky), got shapes "
                         f"{w.shape}, {cx.shape} and {cy.shape}")
    nx, ny = cx.sum(axis=1), cy.sum(axis=1)
    if np.any(nx < 1) or np.any(ny < 1):
        raise ValueError("x_counts and y_counts: every data set needs at least one run a side")
    rng = np.random.default_rng(int(seed))
    out = np.empty((cx.shape[0], 2))
    chunk = max(1, 2_000_000 // (int(reps) * (cx.shape[1] + cy.shape[1])))
    for a in range(0, cx.shape[0], chunk):
        b = slice(a, a + chunk)
        bx, by = _resample(rng, cx[b], reps).astype(float), _resample(rng, cy[b], reps).astype(float)
        stat = np.sum((bx @ w if w.ndim == 2 else np.matmul(bx, w[b])) * by, axis=-1)
        stat /= (nx[b] * ny[b])[:, None]
        out[b] = np.percentile(stat, [2.5, 97.5], axis=1).T
    return out


def _wins(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``wins[i, j]``: 1 when ``x[i] > y[j]``, 0.5 on a tie, 0 else."""
    return (x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])


def _sides(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    a, b = _scores("x", x), _scores("y", y)
    if a.shape[1] != 1 or b.shape[1] != 1:
        raise ValueError(f"x and y must be (runs,) per-seed values of one task, got shapes {a.shape} and {b.shape}")
    return a[:, 0], b[:, 0]


_FPR_CACHE: dict[tuple, float] = {}
_NEEDED_CACHE: dict[tuple, float] = {}


def false_positive_rate(x: Any, y: Any, *, sims: int = 1000, reps: int | None = None, seed: int = 0) -> float:
    """How often the verdict rule detects a difference (its interval excludes 0.5) where there is none, at this
    comparison's seed counts: both arms drawn from one distribution, the comparison's pooled per-seed values
    permuted between the arms (``len(x)`` and ``len(y)`` runs), the rule replayed on each draw.

    With no tied values the rate depends on the seed counts only (the rule reads ranks): about 21% at 3 seeds a
    side, 8.7% at 5 (SPEC 10); ties (runs that all score 500, or all never) change it, and count as they are.

    Parameters
    ----------
    x, y : array_like
        ``(runs,)`` per-seed values of the two arms (finite).
    sims : int, default 1000
        Simulated data sets (the rate's standard error is about ``sqrt(rate / sims)``).
    reps : int, optional
        Bootstrap replications of each interval (the rule's own, :func:`current_reps`).
    seed : int, default 0
        Seed of the simulation.

    Returns
    -------
    float
        The fraction of null data sets the rule reads as agrees or disagrees with the interval off 0.5.
    """
    a, b = _sides(x, y)
    check_positive("sims", sims, integer=True)
    reps = current_reps() if reps is None else reps
    pooled = np.concatenate([a, b])
    _, ties = np.unique(pooled, return_counts=True)  # the permutation null depends on the tie pattern only
    key = (a.size, b.size, tuple(ties), int(sims), int(reps), int(seed))
    if key not in _FPR_CACHE:
        values = np.repeat(np.arange(ties.size, dtype=float), ties)  # the pattern's ranks, ties kept
        rng = np.random.default_rng(int(seed))
        order = np.argsort(rng.random((int(sims), pooled.size)), axis=1)
        xs, ys = values[order[:, :a.size]], values[order[:, a.size:]]
        wins = (xs[:, :, None] > ys[:, None, :]) + 0.5 * (xs[:, :, None] == ys[:, None, :])
        ci = rule_intervals(wins, np.ones((int(sims), a.size), dtype=int), np.ones((int(sims), b.size), dtype=int),
                            reps=reps, seed=seed + 1)
        _FPR_CACHE[key] = float(np.mean((ci[:, 0] > 0.5) | (ci[:, 1] < 0.5)))
    return _FPR_CACHE[key]


def seeds_needed(x: Any, y: Any, *, power: float = 0.8, sims: int = 200, reps: int | None = None,
                 seed: int = 0, grid: Sequence[int] = SEED_GRID) -> float:
    """Seeds a side at which the verdict rule would separate two arms with ``power``, if each arm's runs were
    like its observed ones: both arms resampled from their own per-seed values at ``n`` seeds each, the rule
    replayed, ``n`` the smallest of ``grid`` whose interval excludes 0.5 on the observed side in a fraction
    ``power`` of the draws.

    Parameters
    ----------
    x, y : array_like
        ``(runs,)`` observed per-seed values of the two arms (finite).
    power : float, default 0.8
        The fraction of draws that must separate.
    sims : int, default 200
        Simulated data sets per seed count (the power's standard error near 0.8 is then about 0.03).
    reps : int, optional
        Bootstrap replications of each interval (default half of :func:`current_reps`, 1000 of the rule's 2000:
        its ends move by about 0.01, the seed count found rarely by one step of ``grid``; the simulation stays a
        few seconds a comparison).
    seed : int, default 0
        Seed of the simulation.
    grid : sequence of int, default :data:`SEED_GRID`
        The seed counts tried (power grows with the seed count: a bisection over them).

    Returns
    -------
    float
        The seeds a side; ``inf`` when the observed effect is nil (P(X > Y) = 0.5, e.g. every value tied) or the
        largest count of ``grid`` does not reach ``power`` (null at any budget a study can pay).
    """
    a, b = _sides(x, y)
    if not 0.0 < float(power) < 1.0:
        raise ValueError(f"power must be in (0, 1), got {power}")
    check_positive("sims", sims, integer=True)
    reps = max(1, current_reps() // 2) if reps is None else reps
    counts = sorted({int(check_positive("grid", n, integer=True)) for n in grid})
    if not counts:
        raise ValueError("grid must name at least one seed count")
    key = (tuple(np.sort(a)), tuple(np.sort(b)), float(power), int(sims), int(reps), int(seed), tuple(counts))
    if key in _NEEDED_CACHE:
        return _NEEDED_CACHE[key]
    wins = _wins(a, b)
    p = float(np.mean(wins))
    if p == 0.5:
        return math.inf

    def reached(n: int) -> bool:
        """Whether ``n`` seeds a side reach the power: draws in batches of 50, stopping once the hits so far
        decide it whatever the remaining draws give."""
        rng = np.random.default_rng([int(seed), n])
        hits = done = 0
        while done < int(sims):
            m = min(50, int(sims) - done)
            cx = rng.multinomial(n, np.full(a.size, 1.0 / a.size), size=m)
            cy = rng.multinomial(n, np.full(b.size, 1.0 / b.size), size=m)
            ci = rule_intervals(wins, cx, cy, reps=reps, seed=int(rng.integers(2**31)))
            hits += int(np.sum(ci[:, 0] > 0.5 if p > 0.5 else ci[:, 1] < 0.5))
            done += m
            if hits >= power * sims or hits + (int(sims) - done) < power * sims:
                break
        return hits >= power * sims

    lo, hi = 0, len(counts) - 1
    if not reached(counts[hi]):
        _NEEDED_CACHE[key] = math.inf
        return math.inf
    while lo < hi:  # the smallest count that reaches the power
        mid = (lo + hi) // 2
        if reached(counts[mid]):
            hi = mid
        else:
            lo = mid + 1
    _NEEDED_CACHE[key] = float(counts[lo])
    return _NEEDED_CACHE[key]


def overlap_false_positive_rate(x: Any, y: Any, *, sims: int = 1000, reps: int | None = None,
                                seed: int = 0) -> float:
    """How often "one method ahead of another" (their 95% IQM intervals, :func:`iqm_interval`, do not overlap)
    reads a difference where there is none, at this comparison's seed counts: the pooled per-seed values permuted
    between the arms, each arm's interval replayed (percentile bootstrap of the 25% trimmed mean over its runs).

    Parameters
    ----------
    x, y : array_like
        ``(runs,)`` per-seed values of the two arms (finite).
    sims : int, default 1000
        Simulated data sets.
    reps : int, optional
        Bootstrap replications of each interval (default :func:`current_reps`).
    seed : int, default 0
        Seed of the simulation.

    Returns
    -------
    float
        The fraction of null data sets whose two intervals are disjoint.
    """
    a, b = _sides(x, y)
    check_positive("sims", sims, integer=True)
    reps = current_reps() if reps is None else reps
    check_positive("reps", reps, integer=True)
    pooled = np.concatenate([a, b])
    _, ties = np.unique(pooled, return_counts=True)
    key = ("overlap", a.size, b.size, tuple(ties), int(sims), int(reps), int(seed))
    if key not in _FPR_CACHE:
        values = np.repeat(np.arange(ties.size, dtype=float), ties)  # ranks suffice: the IQM is monotone
        rng = np.random.default_rng(int(seed))
        order = np.argsort(rng.random((int(sims), pooled.size)), axis=1)

        def interval(arm: np.ndarray) -> np.ndarray:
            n = arm.shape[1]
            cut = int(0.25 * n)
            out = np.empty((arm.shape[0], 2))
            step = max(1, 4_000_000 // (int(reps) * n))
            for i in range(0, arm.shape[0], step):  # a chunk of data sets at a time, all resampled at once
                part = arm[i:i + step]
                idx = rng.integers(0, n, size=(part.shape[0], int(reps), n))
                draws = np.sort(np.take_along_axis(part[:, None, :], idx, axis=2), axis=2)
                out[i:i + step] = np.percentile(draws[:, :, cut:n - cut].mean(axis=2), [2.5, 97.5], axis=1).T
            return out

        ia, ib = interval(values[order[:, :a.size]]), interval(values[order[:, a.size:]])
        _FPR_CACHE[key] = float(np.mean((ia[:, 0] > ib[:, 1]) | (ib[:, 0] > ia[:, 1])))
    return _FPR_CACHE[key]
