"""The paper's Fig. 4a as a clean comparison: the tabular suite on CliffWalking-v1 over 10 seeds.

Every method runs on the same grid (gymnasium's CliffWalking-v1), with one generator per run and the greedy
policy evaluated after every episode (step cap 100). For each method it reports, over the seeds, the episodes
until the greedy return reaches -13 and holds it to the end of the run (median, range, how many seeds get
there), the first episode with a greedy -13 (a lone spike counts there), the mean greedy return over the run,
and the compute: value updates and model look-ups per real step, and the real steps / value updates / model
look-ups spent until the threshold holds. Compute-matched rows give Dyna-Q as many planning updates as
Dyna-MPC spends model look-ups, and Dyna-MPC N = 2 as many look-ups as Dyna-Q.

Run by hand (not in the test suite)::

    python benchmarks/tabular_cliffwalking.py [--seeds 10] [--episodes 500] [--workers 2]

It writes its section of ``benchmarks/RESULTS.md`` with :func:`benchmarks._results.update_section`.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

from learned_mpc.tabular import CLIFF_OPTIMAL_RETURN, episodes_to_threshold, preset_config, run_tabular  # noqa: E402

# (group, label, algo, preset, overrides)
METHODS: list[tuple[str, str, str, str, dict[str, Any]]] = [
    ("paper", "Q-learning", "q-learning", "paper", {}),
    *[("paper", f"n-step TD n={n} (ε 0.1)", "n-step-td", "paper", {"horizon": n}) for n in range(1, 7)],
    ("paper", "Dyna-Q (20 planning)", "dyna-q", "paper", {}),
    *[("paper", f"Dyna-MPC N={n} (20 planning)", "dyna-mpc", "paper", {"horizon": n}) for n in (2, 3, 6)],
    *[("equal ε", f"n-step TD n={n} (ε 0.01)", "n-step-td", "tuned", {"horizon": n}) for n in range(2, 7)],
    *[("equal ε", f"n-step Sarsa n={n} (ε 0.01)", "n-step-td", "tuned", {"horizon": n, "sarsa": True})
      for n in (1, 3, 6)],
    *[("off-policy correct", f"n-step tree backup n={n} (ε 0.1)", "n-step-td", "paper",
       {"horizon": n, "tree_backup": True}) for n in (2, 3, 6)],
    *[("compute-matched", f"Dyna-Q ({k} planning)", "dyna-q", "paper", {"n_planning": k}) for k in (40, 60, 120)],
    ("compute-matched", "Dyna-MPC N=2 (10 planning)", "dyna-mpc", "paper", {"horizon": 2, "n_planning": 10}),
]


def optimal_q(gamma: float = 0.9) -> np.ndarray:
    """Q* of CliffWalking-v1 by value iteration on the env's own transition table.

    Parameters
    ----------
    gamma : float, default 0.9
        Discount factor.

    Returns
    -------
    numpy.ndarray
        ``(48, 4)`` optimal action values.
    """
    import gymnasium as gym

    table = gym.make("CliffWalking-v1").unwrapped.P
    q = np.zeros((48, 4))
    for _ in range(300):
        for s in range(48):
            for a in range(4):
                (_, s_next, r, terminated), = table[s][a]
                q[s, a] = r + (0.0 if terminated else gamma * q[s_next].max())
    return q


EDGE = (np.arange(24, 35), 1)
"""The cliff edge: (row 2, columns 0..10) with action right, the optimal route's pairs."""


def run_one(task: tuple[int, str, str, dict[str, Any], int, int]) -> dict[str, Any]:
    """Run one (method, seed) and return its measurements.

    Parameters
    ----------
    task : tuple
        ``(method index, algo, preset, overrides, seed, episodes)``.

    Returns
    -------
    dict
        Episodes to the threshold (holding and first), greedy returns, compute per step and to the threshold.
    """
    index, algo, preset, overrides, seed, episodes = task
    start = time.perf_counter()
    run = run_tabular(preset_config(algo, preset, **overrides), episodes=episodes, seed=seed)
    wall = time.perf_counter() - start
    returns = np.array(run.eval_returns())
    hold = episodes_to_threshold(returns, CLIFF_OPTIMAL_RETURN)
    hits = np.flatnonzero(returns >= CLIFF_OPTIMAL_RETURN - 1e-9)
    at = run.episode_rows[hold - 1] if hold is not None else None
    return {
        "index": index, "seed": seed, "hold": hold, "first": int(hits[0] + 1) if hits.size else None,
        "auc": float(returns.mean()), "final": float(returns[-1]),
        "updates_per_step": run.agent.value_updates / run.total_steps,
        "lookups_per_step": run.agent.model_lookups / run.total_steps,
        "steps_to_hold": at["step"] if at else None,
        "updates_to_hold": at["cumulative_value_updates"] if at else None,
        "lookups_to_hold": at["cumulative_model_lookups"] if at else None,
        "edge_bias": float(np.mean(run.agent.q[EDGE] - optimal_q(run.config.gamma)[EDGE])),
        "wall_s": wall,
    }


def _median(values: list[float | None]) -> float:
    """Median with 'never' counted as +inf (so a method that fails on most seeds has an infinite median)."""
    return float(np.median([np.inf if v is None else v for v in values]))


def _fmt_median(values: list[float | None], *, scale: float = 1.0, digits: int = 0) -> str:
    med = _median(values)
    if not np.isfinite(med):
        return "never"
    return f"{med / scale:.{digits}f}"


def _fmt_range(values: list[float | None]) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return "–"
    return f"{min(got)}–{max(got)}"


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and write the ``tabular_cliffwalking`` section of RESULTS.md.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2, help="processes (at most 2 on the shared machine)")
    parser.add_argument("--no-write", action="store_true", help="print the table, do not touch RESULTS.md")
    args = parser.parse_args(argv)
    if not 1 <= args.workers <= 2:
        parser.error("--workers must be 1 or 2")
    tasks = [(i, algo, preset, ov, seed, args.episodes)
             for i, (_, _, algo, preset, ov) in enumerate(METHODS) for seed in range(args.seeds)]
    # longest first, so that the two workers finish together
    weight = {i: (1 + ov.get("n_planning", 20 if algo.startswith("dyna") else 0) * ov.get("horizon", 1))
              for i, (_, _, algo, _, ov) in enumerate(METHODS)}
    tasks.sort(key=lambda t: -weight[t[0]])
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        results = pool.map(run_one, tasks, chunksize=1)
    total = time.perf_counter() - start

    lines = [
        "## tabular_cliffwalking: the paper's Fig. 4a on one grid, 10 seeds",
        "",
        f"Command: `python benchmarks/tabular_cliffwalking.py --seeds {args.seeds} --episodes {args.episodes} "
        f"--workers {args.workers}` ({machine_line()}; {total:.0f} s wall in all).",
        "",
        f"CliffWalking-v1 (gymnasium), {args.seeds} seeds (0..{args.seeds - 1}), {args.episodes} training episodes "
        "per run, α 0.1, γ 0.9, ε 0.01 (ε 0.1 for n-step TD in the paper preset), Q initialised to 0, greedy "
        "evaluation after every episode (step cap 100). **Holds -13** = the first episode after which the greedy "
        "return is -13 to the end of the run (a reading limited by the budget; median over seeds, 'never' counted "
        "as infinite; range over the seeds that get there; reached = seeds that get there). "
        "**First -13** = the first greedy -13 (spikes count). "
        "Final = median greedy return after the last episode; mean = greedy return averaged over the run and seeds. "
        "Updates and look-ups per real step are Q-table writes and model outcome reads, averaged over the run; "
        "'to hold' columns are medians of the real steps, value updates and model look-ups (thousands) spent "
        "until the threshold holds. Dyna-MPC's planning target is equ12 on the tabular model (stops at unvisited "
        "pairs and at the goal); n-step TD is n-step Q-learning (n = 1 is Q-learning, with ε 0.1 here); tree "
        "backup is its off-policy-correct form. **Edge Q − Q*** = mean over the cliff-edge pairs of the optimal "
        "route (row 2, columns 0-10, action right) of the final Q minus Q* (value iteration on the env's own "
        "transition table), median over seeds: negative = the route along the edge is undervalued.",
        "",
        "| group | method | holds -13: median | range | reached | first -13: median | final greedy return "
        "| mean greedy return | updates/step | look-ups/step | steps to hold | updates to hold (k) "
        "| look-ups to hold (k) | edge Q − Q* |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, (group, label, *_rest) in enumerate(METHODS):
        rows = sorted((r for r in results if r["index"] == i), key=lambda r: r["seed"])
        hold = [r["hold"] for r in rows]
        lines.append(
            f"| {group} | {label} | {_fmt_median(hold)} | {_fmt_range(hold)} | "
            f"{sum(h is not None for h in hold)}/{len(rows)} | {_fmt_median([r['first'] for r in rows])} | "
            f"{_fmt_median([r['final'] for r in rows])} | {np.mean([r['auc'] for r in rows]):.1f} | "
            f"{np.mean([r['updates_per_step'] for r in rows]):.1f} | "
            f"{np.mean([r['lookups_per_step'] for r in rows]):.1f} | "
            f"{_fmt_median([r['steps_to_hold'] for r in rows])} | "
            f"{_fmt_median([r['updates_to_hold'] for r in rows], scale=1e3, digits=1)} | "
            f"{_fmt_median([r['lookups_to_hold'] for r in rows], scale=1e3, digits=1)} | "
            f"{np.median([r['edge_bias'] for r in rows]):.2f} |"
        )
    markdown = "\n".join(lines) + "\n"
    print(markdown)
    if not args.no_write:
        update_section("tabular_cliffwalking", markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
