"""Study ``precision-parity``: does ``precision="bf16-mixed"`` learn what fp32 learns? (issue 15, item 4)

Pendulum-v1: DDPG and DDPG-MPC N = 2; CartPole-v1: DQN and DQN-MPC N = 2; each in fp32 and in bf16-mixed
(``--set precision=bf16-mixed``), the tuned preset and the sample-efficiency study's protocol (Pendulum 20k
steps evaluated every 500, CartPole 50k every 2000, 10 deterministic evaluation episodes, 5 seeds from 100).
The fp32 runs have exactly the options of the ``sample-efficiency`` study's runs, so the run store shares
them between the two studies. Each bf16 method is reported against its fp32 twin: the interquartile mean of
the area under the curve with its 95% interval and P(AUC of bf16 > AUC of fp32) with its interval (rliable,
SPEC section 8); the parity table says "parity" where that interval contains 0.5 and names the side
otherwise. Make bf16 the default only if every row says parity.

    mpc-bridge study precision-parity --workers 2          # the full preset (5 seeds from 100)
    mpc-bridge study precision-parity --quick              # a smoke test of the path (seconds)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from studies.sample_efficiency import FULL as SAMPLE_EFFICIENCY_FULL
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, dqn_exploration, register_study

__all__ = ["STUDY", "build", "grid", "FULL", "QUICK", "parity_report"]

FULL = SAMPLE_EFFICIENCY_FULL
"""The full preset: the ``sample-efficiency`` study's (seed count, per env (steps, eval_every), evaluation
episodes), so that the fp32 runs are that study's."""
QUICK = {"seeds": 1, "Pendulum-v1": (200, 200), "CartPole-v1": (200, 200), "eval_episodes": 1,
         "overrides": {"learning_starts": 100, "gate_every": 50, "eps_m": 10.0, "ramp_updates": 50}}
"""The ``--quick`` preset: quick networks, 100 updates per run with the model gate open."""

PRECISIONS = {"fp32": "fp32", "bf16-mixed": "bf16"}
"""Precision -> the suffix of the method label."""


def grid() -> list[tuple[str, dict[str, Any], str]]:
    """The methods: ``(env, train options without seed and budget, precision)``."""
    rows = []
    for env, base, mpc in (("Pendulum-v1", "ddpg", "ddpg-mpc"), ("CartPole-v1", "dqn", "dqn-mpc")):
        for precision in PRECISIONS:
            rows.append((env, {"algo": base}, precision))
            rows.append((env, {"algo": mpc, "horizon": 2}, precision))
    return rows


def _label(options: dict[str, Any], precision: str) -> str:
    algo = options["algo"].upper()
    name = f"{algo} N={options['horizon']}" if "horizon" in options else algo
    return f"{name} {PRECISIONS[precision]}"


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's ``"train"`` runs, seeds outermost.

    Parameters
    ----------
    quick : bool
        The quick preset (:data:`QUICK`) instead of the full one (:data:`FULL`).
    seeds : int, optional
        Number of seeds (default the preset's).
    first_seed : int, optional
        First seed (default 100; below 100 the report is marked as development).

    Returns
    -------
    list of RunSpec
        One run per (seed, env, method, precision).
    """
    preset = QUICK if quick else FULL
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    specs = []
    for seed in range(start, start + (seeds or preset["seeds"])):
        for env, opts, precision in grid():
            steps, every = preset[env]
            overrides: dict[str, Any] = dict(preset.get("overrides", {}))
            if env == "CartPole-v1" and not quick:  # the sample-efficiency study's exploration schedule
                overrides.update(dqn_exploration(steps))
            if precision != "fp32":  # fp32 is the default: the runs stay those of sample-efficiency
                overrides["precision"] = precision
            options = {"env_id": env, **opts, "steps": steps, "seed": seed, "eval_every": every,
                       "eval_episodes": preset["eval_episodes"], "quick": quick, "overrides": overrides}
            specs.append(RunSpec("train", options, {"method": _label(opts, precision)}))
    return specs


def parity_report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str | None:
    """The parity table: per bf16 method against its fp32 twin, IQM of the AUC and P(bf16 > fp32), with
    95% intervals, and the verdict.

    Parameters
    ----------
    rows : list of dict
        The rows of ``results.csv`` (unused).
    runs : list of dict
        One dict per run (tags, ``status``, ``auc`` for the done ones).
    folder : pathlib.Path
        The study folder (unused: the table goes into ``summary.md``).
    """
    import numpy as np

    from mpc_bridge.metrics import iqm_interval, probability_of_improvement
    from studies.report import chance_note, seeds_cell

    auc: dict[tuple[str, str], list[float]] = {}
    for r in runs:
        if r.get("status") == "done":
            auc.setdefault((r["env"], r["method"]), []).append(float(r["auc"]))
    lines = ["## Parity of bf16-mixed against fp32 (area under the evaluation curve)", "",
             "| env | method | seeds | IQM AUC fp32 [95% CI] | IQM AUC bf16 [95% CI] | P(bf16 > fp32) [95% CI] "
             "| verdict |", "|---|---|---|---|---|---|---|"]
    found = False
    tested = []
    for (env, method), values in auc.items():
        if not method.endswith(" bf16") or (env, method[:-5] + " fp32") not in auc:
            continue
        twin = method[:-5] + " fp32"
        x, y = np.asarray(values), np.asarray(auc[(env, twin)])
        iqm = iqm_interval({"bf16": x, "fp32": y})
        p, lo, hi = probability_of_improvement(x, y)
        verdict = "parity" if lo <= 0.5 <= hi else ("bf16 better" if lo > 0.5 else "bf16 worse")
        tested.append((x, y, (p, lo, hi)))
        cell = "{:.4g} [{:.4g}, {:.4g}]"
        lines.append(f"| {env} | {method[:-5]} | {len(x)} / {len(y)} | {cell.format(*iqm['fp32'])} | "
                     f"{cell.format(*iqm['bf16'])} | {p:.2f} [{lo:.2f}, {hi:.2f}] | {verdict} |")
        found = True
    if not found:
        return None
    lines += ["", "'parity': the interval of P(bf16 > fp32) contains 0.5. bf16-mixed may become the default only "
              "where every row says parity. Parity is no proof of equality: the seeds a side at which each row's "
              "observed difference would separate with 80% power, " + "; ".join(
                  f"{seeds_cell(x, y, False)}" for x, y, _ in tested) + " (row order).", "",
              chance_note(tested, "rows")]
    return "\n".join(lines)


STUDY = register_study(Study(
    name="precision-parity",
    description="bf16-mixed against fp32 training: DDPG / DDPG-MPC N=2 on Pendulum-v1 and DQN / DQN-MPC N=2 on "
                "CartPole-v1, IQM AUC and P(bf16 > fp32) with intervals.",
    build=build,
    x_axis="step",
    baselines={"DDPG bf16": "DDPG fp32", "DDPG-MPC N=2 bf16": "DDPG-MPC N=2 fp32", "DQN bf16": "DQN fp32",
               "DQN-MPC N=2 bf16": "DQN-MPC N=2 fp32"},
    report=parity_report,
    cpu_hours="the 20 bf16 runs 0.9 h of run wall time summed (two workers, shared 2-core machine, 2026-12-15); the 20 "
              "fp32 runs are sample-efficiency's",
))
