"""The ``paper-cliffwalking`` report beyond the runner's table: Fig. 4a as small multiples and a verdict per claim.

Figures (tidy CSV ``fig4a_curves.csv`` / ``first_hold.csv`` behind each):

- ``fig4a.png``: one panel per question, at most five curves each, median with an interquartile band over
  seeds: n-step TD n = 1..3 and n = 4..6; Dyna-Q against Dyna-MPC (every pair of the rollout, the paper's
  reading); the three update forms of Dyna-MPC at N = 2, 3 and 6, each next to Dyna-Q;
- ``first_hold.csv``: first hold (headline) per method, median and the seeds' range (the runner draws it as
  points with ranges in ``CliffWalking-v1_first_hold.png``).

``fig4a.png`` replaces the runner's generic curve figure (``CliffWalking-v1.png``, removed): a reader needs the
paper's questions one per panel, not 17 methods grouped by baseline.

Claims (the paper's text on Fig. 4a), each read on first hold with :func:`mpc_bridge.metrics.probability_of_improvement`
(rliable, 95% stratified bootstrap) of the score ``-first_hold`` (a run that never holds scores ``-(episodes + 1)``,
later than any run that holds; ties count one half) and :func:`mpc_bridge.metrics.verdict` against 0.5.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.io import atomic_write, atomic_write_text, read_csv, write_csv
from mpc_bridge.metrics import first_hold, probability_of_improvement, seed_summary, verdict

__all__ = ["report", "PANELS", "CLAIMS", "hold_by_run", "claim_rows"]

THRESHOLD = -13.0
"""CliffWalking-v1's threshold (SPEC 8: the optimal greedy return)."""

PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("n-step TD (ε 0.1), n = 1..3", ("n-step-td n=1", "n-step-td n=2", "n-step-td n=3")),
    ("n-step TD (ε 0.1), n = 4..6", ("n-step-td n=4", "n-step-td n=5", "n-step-td n=6")),
    ("Dyna-Q vs Dyna-MPC (rollout, Algorithm 2)",
     ("dyna-q", "dyna-q 40 planning", "dyna-mpc N=2", "dyna-mpc N=3", "dyna-mpc N=6")),
    *((f"Dyna-MPC N={n}: update forms", ("dyna-q", f"dyna-mpc N={n}", f"dyna-mpc N={n} sampled-pair",
                                         f"dyna-mpc N={n} one-step")) for n in (2, 3, 6)),
)
"""(panel title, method labels): the small multiples of ``fig4a.png`` (labels as in the study's grid)."""

CLAIMS: tuple[tuple[str, str, str], ...] = (
    ("Dyna-MPC N=2 holds the optimum in fewer episodes than Dyna-Q", "dyna-mpc N=2", "dyna-q"),
    ("Dyna-MPC N=3 holds the optimum in fewer episodes than Dyna-Q", "dyna-mpc N=3", "dyna-q"),
    ("Dyna-MPC N=6 holds the optimum in fewer episodes than Dyna-Q", "dyna-mpc N=6", "dyna-q"),
    ("Dyna-MPC N=2 holds it in fewer episodes than n-step TD n=2 (no cumulative deviation)", "dyna-mpc N=2",
     "n-step-td n=2"),
    ("Dyna-MPC N=3 holds it in fewer episodes than n-step TD n=3", "dyna-mpc N=3", "n-step-td n=3"),
    ("Dyna-MPC N=6 holds it in fewer episodes than n-step TD n=6", "dyna-mpc N=6", "n-step-td n=6"),
    ("Dyna-MPC: larger N, fewer episodes (N=3 before N=2)", "dyna-mpc N=3", "dyna-mpc N=2"),
    ("Dyna-MPC: larger N, fewer episodes (N=6 before N=3)", "dyna-mpc N=6", "dyna-mpc N=3"),
    ("Dyna-MPC N=6 improves on N=2 (the paper: a limited improvement, at more compute; see the compute table)",
     "dyna-mpc N=6", "dyna-mpc N=2"),
    ("Dyna-Q converges faster than Q-learning (n-step TD n=1)", "dyna-q", "n-step-td n=1"),
    ("n-step TD: larger n rises to convergence faster (n=6 before n=1)", "n-step-td n=6", "n-step-td n=1"),
)
"""(claim, method, baseline): the claim is "method holds -13 earlier than baseline" (P > 0.5)."""

ABLATIONS: tuple[tuple[str, str, str], ...] = tuple(
    (f"N={n}: every rollout pair (equ12) before {other}", f"dyna-mpc N={n}", f"dyna-mpc N={n} {other}")
    for n in (2, 3, 6) for other in ("sampled-pair", "one-step"))
"""The update-form ablation read the same way (no paper claim: the paper states only Algorithm 2)."""

COMPUTE_MATCHED: tuple[tuple[str, str, str], ...] = (
    ("Dyna-MPC N=2 holds it before Dyna-Q with 40 planning samples (about the same look-ups and Q writes per step)",
     "dyna-mpc N=2", "dyna-q 40 planning"),
)
"""The compute-matched question (SPEC 5: report model updates per real step next to returns)."""


def _runs(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, int], list[tuple[int, float]]]:
    runs: dict[tuple[str, int], list[tuple[int, float]]] = {}
    for r in rows:
        runs.setdefault((str(r["method"]), int(r["seed"])), []).append((int(r["episode"]), float(r["eval_return"])))
    return {k: sorted(v) for k, v in runs.items()}


def hold_by_run(rows: Sequence[dict[str, Any]]) -> dict[str, dict[int, float]]:
    """First hold (episodes, ``nan`` = never) of every run in ``results.csv`` rows.

    Parameters
    ----------
    rows : sequence of dict
        Rows with ``method``, ``seed``, ``episode`` and ``eval_return``.

    Returns
    -------
    dict
        ``method -> {seed: first hold}``, methods in the order they first appear.
    """
    out: dict[str, dict[int, float]] = {}
    for (method, seed), pts in _runs(rows).items():
        out.setdefault(method, {})[seed] = first_hold([p[0] for p in pts], [p[1] for p in pts], THRESHOLD)
    return out


def _scores(holds: dict[int, float], never: float) -> np.ndarray:
    return np.array([-(never if math.isnan(h) else h) for _, h in sorted(holds.items())], dtype=float)


def claim_rows(rows: Sequence[dict[str, Any]], claims: Sequence[tuple[str, str, str]] = CLAIMS, *,
               reps: int | None = None, planned: Mapping[str, int] | None = None) -> list[dict[str, Any]]:
    """Each claim's medians, P(method holds earlier than baseline) with its interval, and the verdict.

    Parameters
    ----------
    rows : sequence of dict
        ``results.csv`` rows.
    claims : sequence of (claim, method, baseline)
        Default :data:`CLAIMS`.
    reps : int, optional
        Bootstrap replications of each interval (default :func:`mpc_bridge.metrics.current_reps`).
    planned : mapping, optional
        ``method -> runs the study plans`` (every state): a claim whose arms have fewer done seeds gets
        ``interim`` (:func:`studies.report.interim_note`), its verdict read as of now.

    Returns
    -------
    list of dict
        ``claim``, ``method``, ``baseline``, ``method_hold`` / ``baseline_hold`` (:func:`seed_summary`), ``p``,
        ``low``, ``high``, ``verdict``, ``scores`` (the two arms' per-seed scores), and ``interim`` where marked;
        a claim whose method or baseline has no done run gets verdict ``"not run"``.
    """
    from studies.report import interim_note

    holds = hold_by_run(rows)
    never = 1.0 + max((int(r["episode"]) for r in rows), default=0)
    out = []
    for claim, method, base in claims:
        row: dict[str, Any] = {"claim": claim, "method": method, "baseline": base}
        if method not in holds or base not in holds:
            out.append({**row, "verdict": "not run"})
            continue
        x, y = _scores(holds[method], never), _scores(holds[base], never)
        p, lo, hi = probability_of_improvement(x, y, reps=reps)
        out.append({**row, "method_hold": seed_summary(list(holds[method].values())),
                    "baseline_hold": seed_summary(list(holds[base].values())), "p": p, "low": lo, "high": hi,
                    "verdict": verdict(lo, hi, 0.5), "scores": (x, y)})
        done = (x.size, y.size)
        plan = (int((planned or {}).get(method, done[0])), int((planned or {}).get(base, done[1])))
        if done != plan:
            out[-1]["interim"] = interim_note(done, plan)
    return out


def _fmt_hold(s: dict[str, Any]) -> str:
    med = "never" if math.isnan(s["median"]) else f"{s['median']:g}"
    rng = "" if math.isnan(s["min"]) else f" [{s['min']:g}, {s['max']:g}]"
    return f"{med}{rng} ({s['n'] - s['n_never']}/{s['n']} hold)"


def _claims_markdown(title: str, table: list[dict[str, Any]]) -> list[str]:
    from studies.report import chance_note, interim_line, seeds_cell

    lines = [f"## {title}", "", "| claim | method: first hold median [range] | baseline | baseline: first hold "
             "| P(method holds earlier) [95% CI] | verdict | seeds to settle |", "|---|---|---|---|---|---|---|"]
    for c in table:
        if c["verdict"] == "not run":
            lines.append(f"| {c['claim']} | {c['method']}: not run | {c['baseline']} | — | — | not run | — |")
            continue
        need = seeds_cell(*c["scores"], c["verdict"] != "inconclusive") or "—"
        lines.append(f"| {c['claim']} | {c['method']}: {_fmt_hold(c['method_hold'])} | {c['baseline']} "
                     f"| {_fmt_hold(c['baseline_hold'])} | {c['p']:.2f} [{c['low']:.2f}, {c['high']:.2f}] "
                     f"| **{c['verdict']}**" + (f" ({c['interim']})" if "interim" in c else "") + f" | {need} |")
    tested = [(*c["scores"], (c["p"], c["low"], c["high"])) for c in table if c["verdict"] != "not run"]
    if tested:
        lines += ["", chance_note(tested, "claims")]
    interim = sum("interim" in c for c in table)
    if interim:
        lines += ["", interim_line(interim, "claims", len(tested))]
    return lines


def _compute_lines(runs: Sequence[dict[str, Any]]) -> list[str]:
    per: dict[str, list[tuple[float, float]]] = {}
    for r in runs:
        path = Path(str(r.get("folder", ""))) / "episodes.csv"
        if r.get("status") != "done" or not path.is_file():
            continue
        last = read_csv(path)[-1]
        steps = float(last["step"])
        per.setdefault(str(r["method"]), []).append((float(last["cumulative_value_updates"]) / steps,
                                                    float(last["cumulative_model_lookups"]) / steps))
    if not per:
        return []
    lines = ["## Compute per real step (mean over seeds, whole run)", "",
             "| method | Q-table writes / step | model look-ups / step |", "|---|---|---|"]
    for method, v in per.items():
        a = np.array(v)
        lines.append(f"| {method} | {a[:, 0].mean():.1f} | {a[:, 1].mean():.1f} |")
    return lines


def _plot_curves(rows: Sequence[dict[str, Any]], folder: Path) -> None:
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    runs = _runs(rows)
    holds = hold_by_run(rows)
    methods = list(dict.fromkeys(m for m, _ in runs))
    tidy = []
    style = {}
    palette = plt.get_cmap("tab10")
    fixed = {"dyna-q": ("0.25", "-"), "dyna-q 40 planning": ("0.55", "--")}
    for n, c in zip((2, 3, 6), (1, 2, 3)):
        style[f"dyna-mpc N={n}"] = (palette(c), "-")
        style[f"dyna-mpc N={n} sampled-pair"] = (palette(0), "--")
        style[f"dyna-mpc N={n} one-step"] = (palette(4), ":")
    for n in range(1, 7):
        style[f"n-step-td n={n}"] = (palette((n - 1) % 3 + 4 * ((n - 1) // 3)), "-")
    style.update(fixed)
    panels = [(t, [m for m in ms if m in methods]) for t, ms in PANELS]
    panels = [(t, ms) for t, ms in panels if ms]
    cols = 3
    nrows = max(1, math.ceil(len(panels) / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(5.0 * cols, 3.6 * nrows), squeeze=False, sharey=True)
    low = -100.0
    for ax, (title, ms) in zip(axes.ravel(), panels):
        for m in ms:
            seeds = sorted(s for mm, s in runs if mm == m)
            xs = sorted({e for s in seeds for e, _ in runs[(m, s)]})
            curves = np.array([[dict(runs[(m, s)]).get(x, np.nan) for x in xs] for s in seeds], dtype=float)
            med = np.nanmedian(curves, axis=0)
            lo, hi = np.nanpercentile(curves, 25, axis=0), np.nanpercentile(curves, 75, axis=0)
            color, ls = style.get(m, ("k", "-"))
            ax.plot(xs, med, color=color, ls=ls, lw=1.5, label=f"{m} ({len(seeds)} seeds)")
            low = min(low, float(np.nanmin(lo)))
            ax.fill_between(xs, lo, hi, color=color, alpha=0.15, lw=0)
            tidy.extend({"panel": title, "method": m, "episode": x, "median": a, "q25": b, "q75": c}
                        for x, a, b, c in zip(xs, med, lo, hi))
        ax.axhline(THRESHOLD, color="0.4", lw=0.8, ls="--")
        ax.set_xscale("log")
        last = [h for m in ms for h in holds[m].values()]
        if all(h <= 80 for h in last):  # nan compares False: a panel with a run that never holds shows it all
            ax.set_xlim(0.9, 100)
            title += f"\n(episodes 1-100; every run holds -13 from episode {max(last):g} at the latest)"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("training episode")
        ax.legend(fontsize=7, loc="lower right", framealpha=0.9)
    axes[0, 0].set_ylim(-105, 0)  # shared y
    clipped = f"; y clipped at -105 (lowest band value {low:.0f})" if low < -105 else ""
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("greedy return (median, IQR)")
    fig.suptitle("CliffWalking-v1 (paper Fig. 4a): greedy evaluation after every episode; dashed grey line -13"
                 + clipped, fontsize=10)
    fig.tight_layout()
    atomic_write(folder / "fig4a.png", lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    write_csv(folder / "fig4a_curves.csv", tidy, ("panel", "method", "episode", "median", "q25", "q75"))


def _hold_table(rows: Sequence[dict[str, Any]], folder: Path) -> None:
    """``first_hold.csv``: per method the seeds, how many never hold, the median and range of first hold."""
    holds = hold_by_run(rows)
    tidy = []
    for m, h in holds.items():
        s = seed_summary(list(h.values()))
        tidy.append({"method": m, "seeds": s["n"], "never": s["n_never"], "median": s["median"], "min": s["min"],
                     "max": s["max"]})
    write_csv(folder / "first_hold.csv", tidy, ("method", "seeds", "never", "median", "min", "max"))


def report(rows: list[dict[str, Any]], *rest: Any) -> str:
    """The study's extra report: ``fig4a.png`` and its CSV, ``first_hold.csv`` and ``claims.md``.

    Parameters
    ----------
    rows : list of dict
        The study's ``results.csv`` rows (done runs only).
    *rest
        ``(runs, folder)`` (the runner's per-run dicts, for the compute table) or ``(folder,)``.

    Returns
    -------
    str
        The markdown of ``claims.md`` (verdicts per paper claim, the update-form ablation, compute per step),
        appended to ``summary.md`` by the runner.
    """
    if not rest or len(rest) > 2:
        raise ValueError("report takes (rows, runs, folder) or (rows, folder)")
    folder = Path(rest[-1])
    runs = rest[0] if len(rest) == 2 else []
    if not rows:
        return ""
    _plot_curves(rows, folder)
    # fig4a.png is this study's learning-curve figure (6 questions, at most 5 curves each): the runner's generic
    # one (17 methods grouped by baseline, n-step TD lumped "for reference" against Dyna-Q) would repeat it worse
    (folder / "CliffWalking-v1.png").unlink(missing_ok=True)
    _hold_table(rows, folder)
    lines = ["## Verdicts per paper claim (first hold, the headline)", "",
             "P = P(method's first hold is earlier than the baseline's) over seeds, from rliable with a 95% "
             "stratified bootstrap interval (`mpc_bridge.metrics.probability_of_improvement`); a seed that never "
             "holds counts as later than any that does, ties count one half. Verdict (`mpc_bridge.metrics.verdict`) "
             "against 0.5: agrees when the whole interval is above, disagrees when it is at or below, "
             "inconclusive when it straddles. Figures: `fig4a.png` (curves, small multiples), "
             "`CliffWalking-v1_first_hold.png` (first hold as points with ranges).", ""]
    from studies.report import planned_counts

    plan = planned_counts(runs) or None  # (called with rows alone: nothing known beyond the done runs)
    lines += _claims_markdown("Paper claims (Fig. 4a text)", claim_rows(rows, CLAIMS, planned=plan))[2:]
    lines += [""] + _claims_markdown("Ablation: Dyna-MPC's update form (not a paper claim)",
                                     claim_rows(rows, ABLATIONS, planned=plan))
    lines += [""] + _claims_markdown("Compute-matched (not a paper claim)",
                                     claim_rows(rows, COMPUTE_MATCHED, planned=plan))
    compute = _compute_lines(runs)
    if compute:
        lines += [""] + compute
    text = "\n".join(lines) + "\n"
    atomic_write_text(folder / "claims.md", text)
    return text
