"""Gather a study's done runs into one tidy CSV, a summary table with intervals and learning-curve figures.

Only runs that are done in the run store enter a table or a figure; a failed run (an exception, a corrupt
checkpoint, a folder that holds another run) is named in ``summary.md`` with its error, and its partial
``eval.csv`` never counts. Every number comes from :mod:`mpc_bridge.metrics` (SPEC section 8): per run the
first hold (headline), first reach, area under the curve and final return; across seeds the median with its
range and never count, the interquartile mean of the area with a 95% stratified bootstrap interval, and the
probability of improvement over the study's baseline (``rliable``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.io import atomic_write, atomic_write_text, read_csv, write_csv
from mpc_bridge.metrics import (
    MIN_VERDICT_SEEDS,
    common_grid_aucs,
    current_reps,
    curve_metrics,
    excludes_half,
    false_positive_rate,
    iqm_interval,
    probability_of_improvement,
    seed_summary,
    seeds_needed,
    verdict,
)
from studies.spec import REPORT_SEED_MIN, Study
from studies.store import RunStore, StoredRun

__all__ = ["gather", "write_report", "gate_never_opened", "run_gate_never_opened", "summary_rows", "run_metrics",
           "RESULT_COLUMNS", "RUN_COLUMNS", "GROUP", "panels", "baseline_of", "format_number", "aligned_curves",
           "common_grid_auc", "chance_note", "seeds_cell", "HOLD_RULE", "SYMLOG_SPAN", "symlog_threshold"]

TAGS = ("env", "method", "horizon", "model", "buffer_size", "seed")
RESULT_COLUMNS = ("study", *TAGS, "step", "episode", "eval_return", "eval_return_std")
"""Columns of ``results.csv``: one row per (done run, evaluation point)."""
RUN_COLUMNS = ("study", *TAGS, "status", "threshold", "first_hold", "reached_end", "first_reach", "auc", "final",
               "folder", "error")
"""Columns of ``runs.csv``: one row per run of the study, done or not (the metrics of done runs only)."""
GROUP = ("env", "method", "horizon", "model", "buffer_size")
"""The tags that make a configuration; its seeds are its runs."""
MAX_CURVES = 5
"""Curves per figure panel (SPEC section 8)."""


def _threshold(env: str) -> float | None:
    from mpc_bridge.envs.registry import env_spec

    try:
        return env_spec(env).threshold
    except ValueError:  # an env the registry does not know: no threshold metrics
        return None


def gate_never_opened(episodes: Sequence[Mapping[str, Any]]) -> bool:
    """Whether an MPC run's logged gate stayed shut for its whole run (its baseline in disguise).

    Parameters
    ----------
    episodes : sequence of mapping
        Rows of ``episodes.csv``.

    Returns
    -------
    bool
        True when a gate column was logged and never 1 (a baseline logs no gate: False).
    """
    values = []
    for r in episodes:
        try:
            v = float(r.get("gate", ""))
        except (TypeError, ValueError):
            continue
        if math.isfinite(v):
            values.append(v)
    return bool(values) and max(values) <= 0.0


def run_gate_never_opened(folder: str | Path) -> bool:
    """:func:`gate_never_opened` of a run folder's ``episodes.csv`` (False when it has none).

    Parameters
    ----------
    folder : str or path-like
        A done run's folder.

    Returns
    -------
    bool
    """
    path = Path(folder) / "episodes.csv"
    return path.is_file() and gate_never_opened(read_csv(path))


def gather(entries: Sequence[StoredRun], store: RunStore, *, study: str) -> tuple[list[dict], list[dict]]:
    """The rows of the done runs, and one status row per run.

    Parameters
    ----------
    entries : sequence of StoredRun
        The study's runs (:meth:`studies.store.RunStore.entry` of its specs), in grid order.
    store : RunStore
        The store holding them.
    study : str
        Study name, written in the ``study`` column.

    Returns
    -------
    rows : list of dict
        Long-format rows with :data:`RESULT_COLUMNS`, from done runs only.
    runs : list of dict
        One row per distinct (identity, tags) with ``status`` in {"done", "no curve", "failed", "not finished"}, the
        ``folder``, the ``error`` of a failed run and the ``StoredRun`` under ``"_run"``.
    """
    rows: list[dict] = []
    runs: list[dict] = []
    seen: set[tuple] = set()
    for run in entries:
        key = (run.identity, tuple(sorted((k, str(v)) for k, v in run.tags.items())))
        if key in seen:
            continue
        seen.add(key)
        tags = {k: run.tags.get(k, "") for k in TAGS}
        state = store.state(run)
        status, error, points = "not finished", "", []
        if state == "done" and not (run.folder / "eval.csv").exists():
            status = "no curve"  # a job that tabulates nothing (no eval.csv): done, in no table or figure
        elif state == "done":
            path = run.folder / "eval.csv"
            try:
                points = read_csv(path)
                if not points:
                    raise ValueError("no evaluation rows")
                points = [{"step": int(r["step"]), "episode": int(r["episode"]),
                           "eval_return": float(r["eval_return_mean"]), "eval_return_std": float(r["eval_return_std"])}
                          for r in points]
                status = "done"
            except (OSError, KeyError, ValueError, TypeError) as exc:  # TypeError: a short row's None
                status, error, points = "failed", f"done, but {path} is unreadable ({exc})", []
        elif state in ("failed", "foreign", "damaged"):
            status, error = "failed", store.failure(run) or "failed"
        runs.append({**run.tags, "study": study, **tags, "status": status, "folder": str(run.folder), "error": error,
                     "_run": run, "_points": points})
        rows.extend({"study": study, **tags, **p} for p in points)
    return rows, runs


def run_metrics(points: Sequence[dict], threshold: float | None, x: str) -> dict[str, float]:
    """The protocol metrics of one run's curve (:func:`mpc_bridge.metrics.curve_metrics`).

    Parameters
    ----------
    points : sequence of dict
        The run's evaluation points (``step``, ``episode``, ``eval_return``).
    threshold : float or None
        The env's threshold (None: the threshold metrics are never).
    x : {"step", "episode"}
        The axis the threshold metrics count.

    Returns
    -------
    dict
        ``first_reach``, ``first_hold``, ``auc``, ``final``.
    """
    return curve_metrics([p[x] for p in points], [p["eval_return"] for p in points], threshold)


HOLD_RULE = ("First hold (headline): the first evaluation after which every later one stays at or above the env's "
             "threshold (`mpc_bridge.envs.registry`), over at least the run's last 3 evaluations or 10% of them, "
             "whichever is more (`mpc_bridge.metrics.hold_span`); a run above the threshold for a shorter final "
             "stretch (e.g. at its last evaluation alone) is 'reached at the end', counted apart and never a hold; "
             "never = no hold within the run")
"""The first-hold rule in words, as every summary states it (one place)."""


def common_grid_auc(runs: list[dict]) -> dict[str, str]:
    """Replace each done run's ``auc`` by its area on the common env-step grid of its env's runs (SPEC 8).

    The done runs of one env budgeted in episodes (they end at different env steps) are compared with one another
    (the table's rows, the claims), so they share one grid (:func:`mpc_bridge.metrics.common_grid`): their own
    when they all evaluated at the same steps (the AUC is then unchanged), else from the earliest first evaluation
    to the shortest run's end. Runs budgeted in steps evaluate at the same steps at one budget and keep their
    area (different step budgets are different experiments), as do runs evaluated once (reference controllers).
    The runs need their metrics under ``"_m"`` (:func:`run_metrics`).

    Parameters
    ----------
    runs : list of dict
        Status rows from :func:`gather`, modified in place.

    Returns
    -------
    dict
        ``env -> a line naming its grid`` for the envs whose runs evaluated at different steps.
    """
    notes = {}
    for env in sorted({str(r["env"]) for r in runs if r["status"] == "done"}):
        done = [r for r in runs if r["status"] == "done" and str(r["env"]) == env and len(r["_points"]) > 1
                and _budget(r).endswith("episodes")]
        if not done:
            continue
        curves = [([p["step"] for p in r["_points"]], [p["eval_return"] for p in r["_points"]]) for r in done]
        aucs, grid = common_grid_aucs(curves)
        for r, a in zip(done, aucs):
            r["_m"]["auc"] = a
        ends = [max(s) for s, _ in curves]
        if min(ends) != max(ends) or any(len(s) != len(grid) for s, _ in curves):
            notes[env] = (f"{env}: runs end at {format_number(float(min(ends)))} to {format_number(float(max(ends)))} "
                          f"env steps; every AUC is on the common grid {format_number(float(grid[0]))} to "
                          f"{format_number(float(grid[-1]))} steps ({len(grid)} evenly spaced points, each run's "
                          "curve linearly interpolated).")
    return notes


def seeds_cell(x: Any, y: Any, settled: bool) -> str:
    """The seeds a side an inconclusive comparison would need (:func:`mpc_bridge.metrics.seeds_needed`, 80%
    power), as a table cell: ``""`` when settled, ``"null at any budget"`` when the observed effect is nil or
    needs more than the largest count tried.

    Parameters
    ----------
    x, y : array_like
        The two arms' per-seed values.
    settled : bool
        Whether the verdict is settled (agrees or disagrees).
    """
    if settled:
        return ""
    n = seeds_needed(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return "null at any budget" if math.isinf(n) else f"{format_number(n)} a side"


def chance_note(comparisons: Sequence[tuple[Any, Any, Sequence[float]]], what: str = "claims") -> str:
    """What chance alone reads in a table's verdicts (SPEC 8): the false-positive rate of the interval rule at
    each comparison's seed counts (:func:`mpc_bridge.metrics.false_positive_rate`), the number of chance verdicts
    that predicts among them, and how many verdicts the table reads.

    Parameters
    ----------
    comparisons : sequence of (x, y, (p, low, high))
        Per comparison the table gives a verdict on: the two arms' per-seed values and the P(X > Y) interval read.
    what : str, default "claims"
        What the table calls them.

    Returns
    -------
    str
        One paragraph (empty when there is no comparison).
    """
    if not comparisons:
        return ""
    rates: dict[tuple[int, int], list[float]] = {}
    found = 0
    for x, y, p in comparisons:
        a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        rates.setdefault((a.size, b.size), []).append(false_positive_rate(a, b))
        found += excludes_half(p[1], p[2])
    expected = sum(sum(v) for v in rates.values())
    parts = [f"{100 * float(np.mean(v)):.1f}% at {nx}/{ny} seeds ({len(v)} {what})" for (nx, ny), v in
             sorted(rates.items())]
    return (f"Chance: with no difference at all, the rule (95% interval of P off 0.5) reads agrees or disagrees in "
            f"{'; '.join(parts)}, simulated on each comparison's own per-seed values permuted between its arms "
            f"(1000 draws, the rule's {current_reps()}-replicate bootstrap; "
            "`mpc_bridge.metrics.false_positive_rate`). Among "
            f"these {len(comparisons)} {what} that predicts {expected:.1f} chance verdicts; {found} read a "
            "difference. 'Seeds to settle' (inconclusive ones): the seeds a side at which the observed per-seed "
            "values, resampled, would separate with 80% power (`mpc_bridge.metrics.seeds_needed`); 'null at any "
            "budget': the observed effect is nil or needs more than 1000.")


INTERIM_RULE = ("Interim: a comparison whose arms have fewer done seeds than the study plans reads its verdict "
                "as of now, marked 'interim'; the verdict is the one at the planned seeds (read before, and "
                "again as seeds come in, a difference is found by chance more often than the stated rate).")
"""The summary line under a table with an interim verdict (SPEC 8: reports that cannot overstate)."""


def planned_counts(runs: Sequence[Mapping[str, Any]], key: Callable[[Mapping[str, Any]], Any] | None = None
                   ) -> dict[Any, int]:
    """How many runs of each configuration the study's grid plans: its runs counted in every state (done, failed,
    not finished), by ``key`` (default the ``method`` tag, as a string).

    Parameters
    ----------
    runs : sequence of dict
        The report's per-run dicts, all states.
    key : callable, optional
        ``run -> configuration``.

    Returns
    -------
    dict
        ``configuration -> planned runs``.
    """
    return dict(Counter((key or (lambda r: str(r.get("method"))))(r) for r in runs))


def interim_line(count: int, what: str, total: int | None = None) -> str:
    """The line under a table with ``count`` interim verdicts: :data:`INTERIM_RULE` and the count, e.g.
    ``"... 1 of 4 comparisons are interim."``.

    Parameters
    ----------
    count : int
        Interim verdicts in the table.
    what : str
        What they are (``"comparisons"``, ``"claims"``, ...).
    total : int, optional
        Verdicts in the table.

    Returns
    -------
    str
    """
    return f"{INTERIM_RULE} {count}{'' if total is None else f' of {total}'} {what} are interim."


def interim_note(done: tuple[int, int], planned: tuple[int, int]) -> str:
    """The mark of a verdict read before its arms reach their planned seeds, e.g. ``"interim: 18/17 of 30/30
    seeds"``.

    Parameters
    ----------
    done, planned : tuple of int
        Done and planned seeds of (the row, its baseline).

    Returns
    -------
    str
    """
    return f"interim: {done[0]}/{done[1]} of {planned[0]}/{planned[1]} seeds"


def _key(r: dict) -> tuple:
    return tuple(r[k] for k in GROUP)


def summary_rows(runs: list[dict], x: str = "step", baselines: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """One row per configuration of the done runs: the protocol's metrics across seeds.

    Parameters
    ----------
    runs : list of dict
        Status rows from :func:`gather` (with their metrics from :func:`run_metrics` under ``"_m"``).
    x : {"step", "episode"}
        The axis the threshold metrics count.
    baselines : dict, optional
        ``method -> baseline method``: adds the first-hold ratio and P(AUC above the baseline's).

    Returns
    -------
    list of dict
        In grid order: the group tags, ``seeds``, ``threshold``, ``hold`` / ``reach`` (:func:`seed_summary`
        dicts), ``auc_iqm`` (iqm, low, high), ``final_median``, and with a baseline ``baseline``,
        ``hold_ratio``, ``p_better`` (p, low, high).
    """
    groups: dict[tuple, list[dict]] = {}
    planned = planned_counts(runs, _key)
    for r in runs:
        if r["status"] == "done":
            groups.setdefault(_key(r), []).append(r)
    aucs = {key: np.array([r["_m"]["auc"] for r in rs]) for key, rs in groups.items()}
    iqm = iqm_interval({str(k): v for k, v in aucs.items()}) if aucs else {}
    table = []
    for key, rs in groups.items():
        row: dict[str, Any] = dict(zip(GROUP, key))
        row.update(seeds=len(rs), threshold=rs[0]["threshold"],
                   hold=seed_summary([r["_m"]["first_hold"] for r in rs]),
                   at_end=int(sum(r["_m"].get("reached_end") == 1.0 for r in rs)),
                   reach=seed_summary([r["_m"]["first_reach"] for r in rs]),
                   auc_iqm=iqm[str(key)], final_median=float(np.median([r["_m"]["final"] for r in rs])))
        bkey = baseline_of(key, list(groups), baselines)
        if bkey is not None:
            bhold = seed_summary([r["_m"]["first_hold"] for r in groups[bkey]])["median"]
            several = sum(k[0] == key[0] and k[1] == bkey[1] for k in groups) > 1
            row["baseline"] = bkey[1] + (f" buffer {bkey[4]}" if several and bkey[4] != "" else "")
            row["hold_ratio"] = row["hold"]["median"] / bhold if bhold and not math.isnan(bhold) else math.nan
            row["p_better"] = probability_of_improvement(aucs[key], aucs[bkey])
            sides = (len(aucs[key]), len(aucs[bkey]))
            if min(sides) < MIN_VERDICT_SEEDS:  # a degenerate interval: no verdict, no chance count
                row["verdict"] = f"too few seeds ({sides[0]}/{sides[1]}; a verdict needs {MIN_VERDICT_SEEDS} a side)"
                row["seeds_needed"] = ""
            else:
                row["_pair"] = (aucs[key], aucs[bkey], row["p_better"])
                row["verdict"] = verdict(row["p_better"][1], row["p_better"][2], 0.5)
                row["seeds_needed"] = seeds_cell(aucs[key], aucs[bkey], row["verdict"] != "inconclusive")
                if sides != (planned[key], planned[bkey]):
                    row["interim"] = interim_note(sides, (planned[key], planned[bkey]))
        table.append(row)
    return table


def format_number(v: Any, digits: int = 4) -> str:
    """A table cell: ``never`` for a missing value, counts in full (14500, not 1.45e+04), others to ``digits``
    significant digits.

    Parameters
    ----------
    v : Any
        The value.
    digits : int, default 4
        Significant digits of a non-integer float.
    """
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "never"
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e9:  # step and episode counts in full (14500, not 1.45e+04)
            return str(int(v))
        return f"{v:.{digits}g}"
    return str(v)


def _markdown(table: list[dict[str, Any]], x: str) -> str:
    if not table:
        return "_no finished runs_\n"
    unit = "steps" if x == "step" else "episodes"
    with_base = any("baseline" in r for r in table)
    cols = ["env", "method", "horizon", "model", "buffer", "seeds", f"first hold ({unit}): median [min, max]",
            "never held", "reached at the end", "first reach: median", "AUC: IQM [95% CI]", "final: median"]
    if with_base:
        cols += ["baseline", "first hold / baseline's", "P(AUC > baseline) [95% CI]", "AUC better?",
                 "seeds to settle"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table:
        h, q = r["hold"], r["reach"]
        rng = "" if math.isnan(h["min"]) else f" [{format_number(h['min'])}, {format_number(h['max'])}]"
        none = r["threshold"] is None  # no threshold: no run can hold or reach it ("—", not "never")
        cells = [r["env"], r["method"], format_number(r["horizon"]), format_number(r["model"]),
                 format_number(r["buffer_size"]) or "preset",
                 str(r["seeds"]), ("no threshold" if none else format_number(h["median"]) + rng),
                 "" if none else f"{h['n_never']}/{h['n']}", "" if none else f"{r['at_end']}/{h['n']}",
                 "" if none else format_number(q["median"]),
                 "{:.4g} [{:.4g}, {:.4g}]".format(*r["auc_iqm"]), format_number(r["final_median"])]
        if with_base:
            if "baseline" in r:
                p = r["p_better"]
                cells += [r["baseline"], "—" if math.isnan(r["hold_ratio"]) else f"{r['hold_ratio']:.2f}x",
                          "{:.2f} [{:.2f}, {:.2f}]".format(*p),
                          r["verdict"] + (f" ({r['interim']})" if "interim" in r else ""), r["seeds_needed"]]
            else:
                cells += ["", "", "", "", ""]
        # a label holding "|" (the safety-filter study's "DDPG | nominal") would split its cell: escaped
        lines.append("| " + " | ".join(c.replace("|", "\\|") if c != "" else "—" for c in cells) + " |")
    pairs = [r["_pair"] for r in table if "_pair" in r]
    interim = sum("interim" in r for r in table)
    return ("\n".join(lines) + "\n" + (f"\n{chance_note(pairs, 'comparisons with a baseline')}\n" if pairs else "")
            + (f"\n{interim_line(interim, 'comparisons', len(pairs))}\n" if interim else ""))


def _labels(keys: list[tuple]) -> dict[tuple, str]:
    """Legend names the way the tables do: the method, plus the tags that tell apart rows of the same method."""
    out = {}
    for key in keys:
        same = [k for k in keys if k[1] == key[1]]
        extra = [f"{GROUP[i].replace('_size', '')} {key[i]}" for i in (2, 3, 4)
                 if len({k[i] for k in same}) > 1 and key[i] != ""]
        out[key] = " ".join([str(key[1]), *extra])
    return out


def _groups(runs: list[dict], env: str) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        if r["status"] == "done" and r["env"] == env:
            groups.setdefault(_key(r), []).append(r)
    return groups


def baseline_of(key: tuple, keys: Sequence[tuple], baselines: Mapping[str, str] | None) -> tuple | None:
    """The configuration a configuration is compared against: the one rule of the tables and the figures.

    The baseline method is ``baselines[method]``; of its configurations on the same env, the only one, else the
    one with the same buffer, else the one with the preset's buffer.

    Parameters
    ----------
    key : tuple
        Group key ``(env, method, horizon, model, buffer_size)``.
    keys : sequence of tuple
        Every group key of the report.
    baselines : mapping, optional
        ``method -> baseline method`` (:attr:`studies.spec.Study.baselines`).

    Returns
    -------
    tuple or None
        The baseline's key; ``None`` when the method has no baseline or the baseline did not run.
    """
    base = (baselines or {}).get(key[1])
    if base is None:
        return None
    candidates = [k for k in keys if k[0] == key[0] and k[1] == base and k != key]
    if len(candidates) == 1:
        return candidates[0]
    same = [k for k in candidates if k[4] == key[4]]
    preset = [k for k in candidates if k[4] == ""]
    return (same or preset or [None])[0]


def panels(keys: Sequence[tuple], baselines: dict[str, str] | None = None) -> list[list[tuple]]:
    """The figure's small multiples: configurations grouped by their baseline, at most :data:`MAX_CURVES` each.

    Each baseline configuration opens a panel with the methods compared against it (same env and buffer, as
    the table pairs them), split into more panels (the baseline repeated) past :data:`MAX_CURVES` curves. The
    configurations in no comparison follow, next to the first baseline as a reference, in grid order.

    Parameters
    ----------
    keys : sequence of tuple
        Group keys ``(env, method, horizon, model, buffer_size)`` in grid order.
    baselines : dict, optional
        ``method -> baseline method`` (:attr:`studies.spec.Study.baselines`).

    Returns
    -------
    list of list of tuple
        The panels, each a list of keys (the baseline first).
    """
    baselines = baselines or {}
    out: list[list[tuple]] = []
    placed: set[tuple] = set()
    for base in keys:
        members = [k for k in keys if k != base and baseline_of(k, keys, baselines) == base]
        for i in range(0, len(members), MAX_CURVES - 1):
            out.append([base, *members[i:i + MAX_CURVES - 1]])
        if members:
            placed.update([base, *members])
    rest = [k for k in keys if k not in placed]
    ref = [out[0][0]] if out else []
    step = MAX_CURVES - len(ref)
    for i in range(0, len(rest), step):
        out.append([*ref, *rest[i:i + step]])
    return out


def aligned_curves(points: Sequence[Sequence[Mapping[str, Any]]], x: str = "step") -> tuple[list[float], np.ndarray]:
    """Evaluation curves of several runs on one x grid, for a median across runs.

    Runs evaluated at the same x values (step-budgeted runs) are returned as they are. Runs whose evaluation
    points differ (episode-budgeted runs evaluate at different env steps) are held piecewise constant: a run's
    value at ``v`` is its latest evaluation at or before ``v``, on the union of the runs' x values between the
    latest first point and the earliest last point, where every run has a value; a median over the union with
    gaps would jump between the seeds that happen to have a point. Without such a common range, the union is
    used and a run has no value (NaN) outside its own range.

    Parameters
    ----------
    points : sequence of sequences of mappings
        Per run, its evaluation points, each with ``x`` and ``"eval_return"``.
    x : str, optional
        The x key (``"step"`` or ``"episode"``).

    Returns
    -------
    xs : list of float
        The common grid, increasing.
    curves : numpy.ndarray
        Shape ``(runs, len(xs))``.
    """
    series = [sorted((float(p[x]), float(p["eval_return"])) for p in pts) for pts in points]
    if not series or any(not s for s in series):
        raise ValueError("points: every run needs at least one evaluation point")
    union = sorted({v for s in series for v, _ in s})
    if all(len(s) == len(union) for s in series):  # every run evaluated at every x
        return union, np.array([[r for _, r in s] for s in series], dtype=float)
    first, last = max(s[0][0] for s in series), min(s[-1][0] for s in series)
    xs = [v for v in union if first <= v <= last] if first <= last else union
    curves = np.full((len(series), len(xs)), np.nan)
    for i, s in enumerate(series):
        at = np.array([v for v, _ in s])
        vals = np.array([r for _, r in s])
        idx = np.searchsorted(at, xs, side="right") - 1
        inside = (idx >= 0) & (np.asarray(xs) <= at[-1])
        curves[i, inside] = vals[idx[inside]]
    return xs, curves


def panel_colors(grid: Sequence[Sequence[Any]], keys: Sequence[Any], baselines: Mapping[str, str] | None,
                 n_colors: int = 10) -> list[dict[Any, int | None]]:
    """Each panel's colour per curve: ``None`` (black) for the panel's baseline or reference, else a colour index.

    The first curve of a comparison panel (its baseline) and of a panel of the others (the reference, repeated from
    another panel) is black; a curve drawn in several panels keeps one colour wherever it is neither (a baseline
    of one panel may be a compared curve of another: Cliff Walking's dyna-mpc N=2 is compared against dyna-q, and
    its update-form ablations against it); the other curves take the next indices, so within a panel no two
    curves share a colour while there are at most ``n_colors`` curves drawn in several panels plus the panel's own.

    Parameters
    ----------
    grid : sequence of sequences
        The panels (:func:`panels`), each a list of configuration keys, its baseline or reference first.
    keys : sequence
        Every configuration key.
    baselines : mapping, optional
        The study's baseline rule (see :func:`baseline_of`).
    n_colors : int, default 10
        Size of the colour cycle.

    Returns
    -------
    list of dict
        Per panel, ``key -> colour index or None``.
    """
    repeated = [k for k in keys if sum(k in p for p in grid) > 1]
    fixed = {key: i % n_colors for i, key in enumerate(repeated)}
    out = []
    for panel in grid:
        free = iter(range(len(repeated), len(repeated) + len(panel)))
        color: dict[Any, int | None] = {key: fixed[key] if key in fixed else next(free) % n_colors for key in panel}
        compared = any(baseline_of(k, keys, baselines) == panel[0] for k in panel[1:])
        if compared or (len(grid) > 1 and panel[0] in fixed and panel is not grid[0]):  # baseline, or reference
            color[panel[0]] = None
        out.append(color)
    return out


SYMLOG_SPAN = 50.0
"""How many times the typical final return's magnitude the curves' bands must reach below zero before a
learning-curve figure's return axis turns symmetric-log (:func:`symlog_threshold`)."""


def symlog_threshold(finals: Sequence[float], lows: Sequence[float]) -> float | None:
    """The linear range of a symmetric-log return axis, or None for a linear one.

    Parameters
    ----------
    finals : sequence of float
        Each drawn configuration's final median return.
    lows : sequence of float
        Each drawn configuration's lowest lower-quartile return.

    Returns
    -------
    float or None
        The typical magnitude ``m`` (median of ``|finals|``, at least 1) when some band reaches below
        ``-SYMLOG_SPAN * m``; None otherwise (and with nothing drawn).
    """
    f = np.abs(np.asarray(finals, dtype=float))
    f = f[np.isfinite(f)]
    low = np.asarray(lows, dtype=float)
    low = low[np.isfinite(low)]
    if not f.size or not low.size:
        return None
    typical = max(float(np.median(f)), 1.0)
    return typical if float(low.min()) < -SYMLOG_SPAN * typical else None


def _plot(runs: list[dict], env: str, path: Path, x: str, baselines: dict[str, str] | None = None) -> None:
    """Learning curves: median and interquartile band per configuration, grouped by baseline (:func:`panels`);
    a configuration drawn in several panels keeps its colour in each, the others take distinct colours; one
    evaluated only once (a reference controller) is a dotted horizontal line at its median; one whose every seed's
    curve equals that of a configuration drawn before it in the panel is dashed and its legend names the twin.
    Seeds evaluated at different steps (episode budgets) are aligned first (:func:`aligned_curves`). Where the
    bands reach more than :data:`SYMLOG_SPAN` times below the typical final return (the median over configurations
    of their final median's magnitude; e.g. a plant whose early policies blow up), the shared return axis is
    symmetric-log, linear within that typical magnitude (:func:`symlog_threshold`), and its label says so."""
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    groups = _groups(runs, env)
    keys = list(groups)
    labels = _labels(keys)
    grid = panels(keys, baselines)
    cols = min(len(grid), 3)
    nrows = math.ceil(len(grid) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 3.8 * nrows), squeeze=False, sharey=True)
    cmap = plt.get_cmap("tab10")
    thr = _threshold(env)
    finals: list[float] = []
    lows: list[float] = []
    for ax, panel, index in zip(axes.ravel(), grid, panel_colors(grid, keys, baselines, cmap.N)):
        color = {key: "black" if c is None else cmap(c) for key, c in index.items()}
        lowest = math.inf
        compared = any(baseline_of(k, keys, baselines) == panel[0] for k in panel[1:])
        # black first curve: the panel's baseline (compared) or the reference of a panel of the others
        ax.set_title(f"against {labels[panel[0]]}" if compared else f"the others, {labels[panel[0]]} for reference"
                     if index[panel[0]] is None else "", fontsize=8)
        drawn: dict[bytes, str] = {}
        for key in panel:
            runs_ = sorted(groups[key], key=lambda r: str(r.get("seed")))
            xs, curves = aligned_curves([r["_points"] for r in runs_], x)
            lowest = min(lowest, xs[0])
            med = np.nanmedian(curves, axis=0)
            if len(xs) == 1:  # one evaluation, no curve (a controller that does not learn): a reference line
                ax.axhline(med[0], color=color[key], lw=1.1, ls=":",
                           label=f"{labels[key]} (reference, {med[0]:.4g}, n={len(curves)})")
                continue
            same = np.array(xs, dtype=float).tobytes() + curves.tobytes() + str([r.get("seed") for r in runs_]).encode()
            twin = drawn.setdefault(same, labels[key])
            if twin != labels[key]:  # the same runs' numbers as a curve already drawn: dashed on top, and said
                ax.plot(xs, med, color=color[key], lw=1.4, ls="--", label=f"{labels[key]} (n={len(curves)}; "
                        f"identical to {twin})")
                continue
            lo, hi = np.nanpercentile(curves, 25, axis=0), np.nanpercentile(curves, 75, axis=0)
            finals.append(float(med[-1]))
            lows.append(float(np.nanmin(lo)))
            ax.plot(xs, med, color=color[key], lw=1.4, label=f"{labels[key]} (n={len(curves)})")
            ax.fill_between(xs, lo, hi, color=color[key], alpha=0.18, lw=0)
        if thr is not None:
            ax.axhline(thr, color="0.4", lw=0.8, ls="--")
        if x == "episode" and lowest > 0:
            ax.set_xscale("log")
        ax.set_xlabel("env steps" if x == "step" else "episodes")
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(grid):]:
        ax.set_visible(False)
    linear = symlog_threshold(finals, lows)
    if linear is not None:  # shared y: one call scales every panel
        axes.ravel()[0].set_yscale("symlog", linthresh=linear)
    for ax in axes[:, 0]:
        ax.set_ylabel("evaluation return (median, IQR)" if linear is None else
                      f"evaluation return (median, IQR;\nsymlog, linear within ±{linear:.3g})")
    fig.suptitle(env, fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def _budget(run: dict) -> str:
    """A run's configured budget as a label (``"40000 steps"``, ``"500 episodes"``; ``""`` when it has none)."""
    opts = getattr(run.get("_run"), "options", {}) or {}
    if isinstance(opts.get("train"), Mapping):  # a job that trains a run first (e.g. "uav-flights")
        opts = opts["train"]
    for unit in ("steps", "episodes"):
        if opts.get(unit) is not None:
            return f"{format_number(opts[unit])} {unit}"
    return ""


def _plot_hold(runs: list[dict], env: str, path: Path, x: str) -> None:
    """First hold per configuration: the median as a point, each seed that held as a tick and their range as a bar,
    a never median as a red arrow at the end of the configuration's budget (named in its label when the budgets
    differ), the never and reached-at-the-end counts beside it."""
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    groups = _groups(runs, env)
    keys = list(groups)
    labels = _labels(keys)
    asked = {key: {_budget(r) for r in rs} for key, rs in groups.items()}
    mixed = len(set().union(*asked.values())) > 1  # the configured budgets differ: each label says its own
    ticks = [labels[k] + (f" [{', '.join(sorted(asked[k]))}]" if mixed else "") for k in keys]
    fig, ax = plt.subplots(figsize=(max(6.5, 4.5 + 0.07 * max(map(len, ticks), default=0)), 0.9 + 0.32 * len(keys)))
    budget = {key: max((p[x] for r in rs for p in r["_points"]), default=1) for key, rs in groups.items()}
    last = max(budget.values(), default=1)
    for i, key in enumerate(keys):
        holds = [r["_m"]["first_hold"] for r in groups[key]]
        s = seed_summary(holds)
        if not math.isnan(s["min"]):
            ax.plot([s["min"], s["max"]], [i, i], color="0.55", lw=2)
            held = [h for h in holds if not math.isnan(h)]  # each seed that held, so a lone one shows
            ax.plot(held, [i] * len(held), ls="", marker="|", ms=9, mew=1.5, color="0.3")
        if math.isnan(s["median"]):  # never: at the end of this configuration's own budget
            ax.plot([budget[key]], [i], marker=">", color="tab:red", ls="")
        else:
            ax.plot([s["median"]], [i], marker="o", color="tab:blue", ls="")
        at_end = sum(r["_m"].get("reached_end") == 1.0 for r in groups[key])
        note = (f"  never {s['n_never']}/{s['n']}" if s["n_never"] else "") + (f" ({at_end} at the end)" if at_end
                                                                             else "")
        ax.text(last, i, note, va="center", fontsize=7)
    ax.set_yticks(range(len(keys)), ticks, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(left=0, right=last * 1.45)  # room for "never k/n (j at the end)"
    ax.set_xlabel(f"first hold ({'env steps' if x == 'step' else 'episodes'}): median (dot; > never), seeds that "
                  "held (ticks), range (bar)", fontsize=8)
    ax.set_title(f"{env}: threshold {_threshold(env)}", fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def _machines(runs: Sequence[Mapping[str, Any]]) -> str:
    """The machines the done runs ran on (SPEC 8, provenance), with how many runs each: deep runs are not
    bit-reproducible across CPUs, so a report says where its numbers came from."""
    from collections import Counter

    from mpc_bridge.machine import machine_label
    from mpc_bridge.runs import read_summary

    counts: Counter[str] = Counter()
    for r in runs:
        if r["status"] in ("done", "no curve"):
            try:
                info = read_summary(r["_run"].folder).get("machine")
            except (OSError, ValueError):
                info = None
            counts[machine_label(info)] += 1
    if not counts:
        return "Machines: no run done yet."
    return "Machines (runs): " + "; ".join(f"{label} ({n})" for label, n in counts.most_common()) + "."


def write_report(study: Study, entries: Sequence[StoredRun], store: RunStore, folder: Path, *,
                 development: bool = False, quick: bool = False) -> dict[str, str]:
    """Write ``results.csv``, ``runs.csv``, ``summary.md`` and one PNG per env into ``folder``.

    Parameters
    ----------
    study : Study
        The study (its axis, baselines and optional extra report).
    entries : sequence of StoredRun
        The study's runs in the store.
    store : RunStore
        The run store.
    folder : pathlib.Path
        The study folder.
    development : bool, default False
        Some seeds are below 100: the summary says it is a development table, not results. The report also
        says so by itself whenever a run of ``entries`` has a seed below 100, whatever this flag is.
    quick : bool, default False
        The study's quick preset: the first line says so (the runner writes it to ``OUT/NAME-quick``).

    Returns
    -------
    dict
        ``run name -> error`` of the failed runs (named in ``summary.md``).
    """
    folder = Path(folder)
    x = study.x_axis
    rows, runs = gather(entries, store, study=study.name)
    for r in runs:
        r["threshold"] = _threshold(r["env"])
        r["_m"] = run_metrics(r["_points"], r["threshold"], x) if r["status"] == "done" else {}
    grids = common_grid_auc(runs)
    write_csv(folder / "results.csv", rows, RESULT_COLUMNS)
    metric_cols = ("first_hold", "reached_end", "first_reach", "auc", "final")
    write_csv(folder / "runs.csv", [{k: (r["_m"].get(k, "") if k in metric_cols
                                         else r.get(k, "")) for k in RUN_COLUMNS} for r in runs], RUN_COLUMNS)
    table = summary_rows(runs, x=x, baselines=dict(study.baselines))
    seeds = sorted({r["seed"] for r in runs if isinstance(r["seed"], int)})
    development = bool(development) or any(s < REPORT_SEED_MIN for s in seeds)
    head = [f"# {study.name}" + (f" (QUICK PRESET: a smoke test of the pipeline, not results; intervals from "
                                  f"{current_reps()} bootstrap replications)" if quick else ""), "",
            study.description, ""]
    if development:
        head += [f"**DEVELOPMENT: seeds below {REPORT_SEED_MIN} ({format_number(seeds[0])}..); this is no results "
                 f"table (SPEC 8: results use seeds {REPORT_SEED_MIN} and up).**", ""]
    done = sum(r["status"] in ("done", "no curve") for r in runs)
    head += [f"Runs: {done} of {len(runs)} done; seeds {', '.join(map(str, seeds))}."
             + (f" Full preset: {study.cpu_hours}." if study.cpu_hours else ""), "",
             _machines(runs), "",
             HOLD_RULE + "; a median is never when at least half never hold (with an even count the median then "
             "lies between a step and never); no threshold: no hold or reach (—). AUC = mean evaluation return over "
             "the run, on one env-step grid for all runs of an env (runs budgeted in episodes end at different "
             "steps: the grid then ends at the shortest run's end, see below); IQM and P(improvement) over seeds "
             "(each run one value) with 95% stratified bootstrap intervals from rliable (`mpc_bridge.metrics`). "
             "'AUC better?' reads P against 0.5: agrees / disagrees / inconclusive.", ""]
    if grids:
        head += ["AUC grids: " + " ".join(grids.values()), ""]
    text = "\n".join(head) + "\n" + _markdown(table, x)
    failed = {r["_run"].name: r["error"] for r in runs if r["status"] == "failed"}
    gate_closed = [r["_run"].name for r in runs if r["status"] == "done" and r["_run"].kind == "train"
                   and str(r["_run"].options.get("algo", "")).endswith("-mpc")
                   and run_gate_never_opened(r["_run"].folder)]
    unfinished = [r["_run"].name for r in runs if r["status"] == "not finished"]
    if failed:
        text += "\n## Failed runs (in no table or figure; rerun the study to retry them)\n\n"
        text += "".join(f"- {name}: {err.splitlines()[0] if err else 'failed'}\n" for name, err in failed.items())
    if unfinished:
        text += "\n## Unfinished runs (in no table or figure)\n\n" + "".join(f"- {n}\n" for n in unfinished)
    if gate_closed:
        text += ("\n## Model gate never opened (these runs are their baseline in disguise)\n\n"
                 + "".join(f"- {n}\n" for n in gate_closed))
    for env in sorted({r["env"] for r in runs if r["status"] == "done"}):
        _plot(runs, env, folder / f"{env.replace('/', '_')}.png", x, dict(study.baselines))
        hold_png = folder / f"{env.replace('/', '_')}_first_hold.png"
        held = any(r["status"] == "done" and r["env"] == env and not math.isnan(r["_m"]["first_hold"]) for r in runs)
        if _threshold(env) is not None and held:
            _plot_hold(runs, env, hold_png, x)
        elif hold_png.is_file():  # no run holds: a figure of "never" rows carries nothing (the table says it)
            hold_png.unlink()
    if study.report is not None:
        public = [{**{k: v for k, v in r.items() if not k.startswith("_")}, **r["_m"]} for r in runs]
        extra = study.report(rows, public, folder)
        if extra:
            text += "\n" + extra.rstrip("\n") + "\n"
    atomic_write_text(folder / "summary.md", text)
    return failed
