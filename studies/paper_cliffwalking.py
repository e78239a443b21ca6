"""Study ``paper-cliffwalking``: the paper's Fig. 4a on one grid (SPEC section 8, study 1).

n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N in {2, 3, 6}) on ``CliffWalking-v1`` with the paper's settings
(α 0.1, γ 0.9, ε 0.01, 0.1 for n-step TD, 20 planning updates per real step), greedy evaluation after every
episode, and Dyna-Q at 40 planning updates as the compute-matched peer of Dyna-MPC N = 2 (the same model
look-ups per real step). Dyna-MPC updates every pair of its model rollout (Algorithm 2, equ11/equ12); the
sampled-pair and equ10 one-step forms are ablation rows; :mod:`studies.cliffwalking_report` draws the small
multiples and the verdict per claim. Full preset: 10 seeds from 100, 500 episodes; ``--quick``: 2 seeds, 60 episodes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.io import atomic_write_text, read_csv, write_csv
from mpc_bridge.metrics import seed_summary
from studies import cliffwalking_report
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, register_study

__all__ = ["STUDY", "TABULAR_STUDY", "build", "build_tabular", "GRID", "TABULAR_GRID", "ENV", "compute_report"]

ENV = "CliffWalking-v1"

# (method label, algo, horizon, extra config fields)
GRID: tuple[tuple[str, str, int, dict], ...] = (
    *((f"n-step-td n={n}", "n-step-td", n, {}) for n in range(1, 7)),
    ("dyna-q", "dyna-q", 1, {}),
    ("dyna-q 40 planning", "dyna-q", 1, {"n_planning": 40}),
    *((f"dyna-mpc N={N}", "dyna-mpc", N, {}) for N in (2, 3, 6)),
    *((f"dyna-mpc N={N} {form}", "dyna-mpc", N, {"dyna_mpc_update": form})  # ablations of the update form
      for form in ("sampled-pair", "one-step") for N in (2, 3, 6)),
)

# (group, method label, algo, preset, horizon, extra config fields): the benchmark's fair-comparison grid
TABULAR_GRID: tuple[tuple[str, str, str, str, int | None, dict], ...] = (
    ("paper", "Q-learning", "q-learning", "paper", None, {}),
    *(("paper", f"n-step TD n={n} (ε 0.1)", "n-step-td", "paper", n, {}) for n in range(1, 7)),
    ("paper", "Dyna-Q (20 planning)", "dyna-q", "paper", 1, {}),
    *(("paper", f"Dyna-MPC N={n} (20 planning)", "dyna-mpc", "paper", n, {}) for n in (2, 3, 6)),
    *(("equal ε", f"n-step TD n={n} (ε 0.01)", "n-step-td", "tuned", n, {}) for n in range(2, 7)),
    *(("equal ε", f"n-step Sarsa n={n} (ε 0.01)", "n-step-td", "tuned", n, {"sarsa": True}) for n in (1, 3, 6)),
    *(("off-policy correct", f"n-step tree backup n={n} (ε 0.1)", "n-step-td", "paper", n, {"tree_backup": True})
      for n in (2, 3, 6)),
    *(("compute-matched", f"Dyna-Q ({k} planning)", "dyna-q", "paper", 1, {"n_planning": k}) for k in (40, 60, 120)),
    ("compute-matched", "Dyna-MPC N=2 (10 planning)", "dyna-mpc", "paper", 2, {"n_planning": 10}),
)


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs.

    Parameters
    ----------
    quick : bool
        2 seeds and 60 episodes instead of 10 seeds and 500 episodes.
    seeds : int, optional
        Number of seeds (overrides the preset's).
    first_seed : int, optional
        First seed (default 100: reporting seeds).

    Returns
    -------
    list of RunSpec
        One ``"train"`` run per (method, seed); the tag columns come from the options, the label from ``GRID``.
    """
    n_seeds = seeds or (2 if quick else 10)
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    episodes = 60 if quick else 500
    return [RunSpec("train", {"env_id": ENV, "algo": algo, "horizon": horizon, "episodes": episodes, "seed": seed,
                              "preset": "paper", "overrides": dict(extra)}, {"method": label})
            for label, algo, horizon, extra in GRID for seed in range(start, start + n_seeds)]


def build_tabular(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The runs of ``tabular-cliffwalking``: :data:`TABULAR_GRID`, 10 seeds from 100 and 500 episodes (quick: 2, 60).

    Parameters
    ----------
    quick : bool
        2 seeds and 60 episodes.
    seeds : int, optional
        Number of seeds (overrides the preset's).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
        One ``"train"`` run per (method, seed), tagged with its ``method`` label and comparison ``group``.
    """
    n_seeds = seeds or (2 if quick else 10)
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    episodes = 60 if quick else 500
    return [RunSpec("train", {"env_id": ENV, "algo": algo, "horizon": horizon, "episodes": episodes, "seed": seed,
                              "preset": preset, "overrides": dict(extra)}, {"method": label, "group": group})
            for group, label, algo, preset, horizon, extra in TABULAR_GRID for seed in range(start, start + n_seeds)]


def _fmt(v: float, scale: float = 1.0, digits: int = 0) -> str:
    return "never" if math.isnan(v) else f"{v / scale:.{digits}f}"


def compute_report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str:
    """The compute table: value updates and model look-ups per real step, and what was spent until -13 holds.

    Parameters
    ----------
    rows : list of dict
        The study's ``results.csv`` rows (unused: the compute is in each run's ``episodes.csv``).
    runs : list of dict
        One dict per run (tags, ``status``, ``folder``, ``first_hold`` in episodes).
    folder : pathlib.Path
        The study folder: ``compute.csv`` (one row per done run) is written there.

    Returns
    -------
    str
        A markdown section for ``summary.md``: per method the means over seeds of the per-step compute and the
        medians (:func:`mpc_bridge.metrics.seed_summary`, never when at least half never hold) of the real
        steps, value updates and model look-ups (thousands) spent until the greedy return holds -13.
    """
    per_run = []
    for r in runs:
        if r["status"] != "done":
            continue
        eps = read_csv(Path(r["folder"]) / "episodes.csv")
        last = eps[-1]
        hold = r["first_hold"]
        at = None if math.isnan(hold) else next((e for e in eps if float(e["episode"]) == hold), None)
        steps = float(last["step"])
        per_run.append({
            "method": r["method"], "group": r.get("group", ""), "seed": r["seed"], "first_hold": hold,
            "updates_per_step": float(last["cumulative_value_updates"]) / steps,
            "lookups_per_step": float(last["cumulative_model_lookups"]) / steps,
            "steps_to_hold": float(at["step"]) if at else math.nan,
            "updates_to_hold": float(at["cumulative_value_updates"]) if at else math.nan,
            "lookups_to_hold": float(at["cumulative_model_lookups"]) if at else math.nan,
        })
    write_csv(folder / "compute.csv", per_run)
    lines = ["## Compute (value updates and model look-ups per real step; spent until -13 holds)", "",
             "| group | method | seeds | updates/step | look-ups/step | steps to hold | updates to hold (k) "
             "| look-ups to hold (k) |", "|---|---|---|---|---|---|---|---|"]
    for method in dict.fromkeys(p["method"] for p in per_run):
        ps = [p for p in per_run if p["method"] == method]
        med = {k: seed_summary([p[k] for p in ps])["median"] for k in ("steps_to_hold", "updates_to_hold",
                                                                      "lookups_to_hold")}
        lines.append(f"| {ps[0]['group']} | {method} | {len(ps)} | {np.mean([p['updates_per_step'] for p in ps]):.1f} "
                     f"| {np.mean([p['lookups_per_step'] for p in ps]):.1f} | {_fmt(med['steps_to_hold'])} "
                     f"| {_fmt(med['updates_to_hold'], 1e3, 1)} | {_fmt(med['lookups_to_hold'], 1e3, 1)} |")
    text = "\n".join(lines) + "\n"
    atomic_write_text(folder / "compute.md", text)
    return text


STUDY = register_study(Study(
    name="paper-cliffwalking",
    description="Paper Fig. 4a: n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N = 2, 3, 6) on CliffWalking-v1, "
                "paper settings; first hold counts greedy-evaluation episodes to the optimal return -13.",
    build=build,
    x_axis="episode",
    baselines={"dyna-mpc N=2": "dyna-q", "dyna-mpc N=3": "dyna-q", "dyna-mpc N=6": "dyna-q",
               **{f"dyna-mpc N={N} {f}": f"dyna-mpc N={N}" for N in (2, 3, 6) for f in ("sampled-pair", "one-step")}},
    report=cliffwalking_report.report,
    cpu_hours="about 0.07 CPU h (242 s user + sys for the 170 runs and the report, `/usr/bin/time -v`, one worker)",
))

TABULAR_STUDY = register_study(Study(
    name="tabular-cliffwalking",
    description="Fig. 4a as a fair comparison on CliffWalking-v1: the paper rows plus equal-ε n-step TD / Sarsa, "
                "tree backup and compute-matched Dyna-Q / Dyna-MPC, with the compute spent.",
    build=build_tabular,
    x_axis="episode",
    baselines={f"Dyna-MPC N={n} ({k} planning)": "Dyna-Q (20 planning)"
               for n, k in ((2, 20), (3, 20), (6, 20), (2, 10))},
    report=compute_report,
    cpu_hours="about 0.3 CPU h (the earlier benchmark of this grid: 551 s wall on 2 cores)",
))
