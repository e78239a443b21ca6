"""``mpc-bridge demo``: the README's main job, on local files, in a few minutes.

Three small experiments that show the toolkit's one interface:

1. **equ6 = equ8 on a linear-quadratic problem.** ``LinearMPC(P="dare")`` (classical, OSQP) and the
   sampling planner ``LearnedMPC`` over the true model with the LQR terminal value act in the same env
   through the same harness: same first actions, same returns, different compute.
2. **Classical MPC on a nonlinear plant.** LinearMPC on CartPole-v1's upright linearisation, bang-bang.
3. **MPC-RL on Cliff Walking and CartPole.** Dyna-MPC (N = 2) against Q-learning over :data:`CLIFF_EPISODES`
   episodes, and DQN-MPC (N = 2) against DQN at the ``--quick`` budget (budgets where every curve learns; the
   summary says so, or names a curve that did not), through ``learned_mpc.run.train`` (the same call as
   ``mpc-bridge train``), each writing its CSVs.

Everything lands in ``OUT``: ``summary.md``, ``classical.csv``, one run folder per learner and
``learning_curves.png``. Rerunning resumes: finished runs are not redone.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.io import atomic_write, atomic_write_text, read_csv, write_csv

__all__ = ["run_demo", "CLIFF_EPISODES"]

CLIFF_EPISODES = 500
"""Episodes of the demo's Cliff Walking runs: enough for Q-learning's greedy curve to learn (see _learning_runs)."""


def _lq_comparison(seed: int) -> tuple[list[Any], float]:
    import gymnasium as gym

    import mpc_bridge  # noqa: F401  (registers the envs)
    from learned_mpc.planner import LearnedMPC
    from linear_mpc import LinearMPC
    from mpc_bridge.evaluation import evaluate
    from mpc_bridge.lq import LQProblem

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    G, E = np.diag([1.0, 0.1]), np.array([[0.01]])
    env_kwargs = {"A": A, "B": B, "G": G, "E": E, "max_steps": 40}
    lq = LQProblem(A, B, G, E)
    space = gym.make("mpc_bridge/LinearQuadratic-v0", **env_kwargs).action_space
    mpc = LinearMPC((A, B), G, E, horizon=5, P="dare", solver="osqp")
    # CEM settings of tests/test_planner_lq.py, where the planner's first action is checked against equ6.
    planner = LearnedMPC(*lq.torch_model(), horizon=5, action_space=space, seed=seed, noise_std=5.0,
                         samples=512, elites=32, iterations=30, momentum=0.3, dtype="float64")
    results = [
        evaluate(mpc, "mpc_bridge/LinearQuadratic-v0", episodes=3, seed=seed, env_kwargs=env_kwargs,
                 label="LinearMPC P=dare (equ6, OSQP)"),
        evaluate(planner, "mpc_bridge/LinearQuadratic-v0", episodes=3, seed=seed, env_kwargs=env_kwargs,
                 label="LearnedMPC, true model (equ8, CEM)"),
    ]
    x0 = np.array([1.0, -0.5])
    planner.reset(seed=seed)
    gap = float(np.max(np.abs(planner.act(x0) - mpc.control(x0))))
    return results, gap


def _cartpole_classical(seed: int) -> Any:
    from studies.baselines.cartpole import evaluate_cartpole_baseline

    return evaluate_cartpole_baseline(episodes=10, seed=seed)


def _learning_runs(out: Path, seed: int) -> list[dict[str, Any]]:
    from learned_mpc.run import TrainOptions, train
    from mpc_bridge.envs import env_spec

    # Budgets where every curve drawn learns (measured, seeds 0-2): at 150 episodes Q-learning's greedy return was
    # flat at -100 (it first beats -100 at episode 115-152); at 500 it holds the optimal -13 from episode 337-342,
    # Dyna-MPC N = 2 from episode 9; the quick DQN / DQN-MPC go from 10 to 236 / 271 in 4000 steps (seed 0).
    grid = [
        ("CliffWalking-v1", "q-learning", None, {"episodes": CLIFF_EPISODES, "preset": "paper"}),
        ("CliffWalking-v1", "dyna-mpc", 2, {"episodes": CLIFF_EPISODES, "preset": "paper"}),
        ("CartPole-v1", "dqn", None, {"quick": True}),
        ("CartPole-v1", "dqn-mpc", 2, {"quick": True}),
    ]
    rows = []
    for env_id, algo, horizon, extra in grid:
        run_dir = out / "runs" / f"{env_spec(env_id).family}-{algo}"
        t0 = time.perf_counter()
        summary = train(TrainOptions(env_id=env_id, algo=algo, out=run_dir, horizon=horizon, seed=seed,
                                     progress=False, **extra))
        evals = read_csv(run_dir / "eval.csv")
        rets = [float(r["eval_return_mean"]) for r in evals]
        rows.append({
            "env": env_id, "method": algo, "horizon": horizon or 1, "run": str(run_dir.relative_to(out)),
            "steps": int(evals[-1]["step"]) if evals else 0, "episodes": int(evals[-1]["episode"]) if evals else 0,
            "final_eval_return": rets[-1] if rets else float("nan"),
            "mean_eval_return": float(np.mean(rets)) if rets else float("nan"),
            "learned": _learned(rets),
            "wall_s": round(time.perf_counter() - t0, 1), "_curve": evals,
            "_summary": summary,
        })
    return rows


def _learned(returns: list[float]) -> str:
    """``"yes"`` when the curve's last evaluation beats its first, else why the curve is flat (said, not hidden)."""
    if len(returns) < 2:
        return "no: fewer than two evaluations"
    if returns[-1] > returns[0]:
        return "yes"
    return (f"no: flat at {returns[0]:.4g} (this budget is too small for this seed; give more episodes or steps)"
            if max(returns) == min(returns) else f"no: ends at {returns[-1]:.4g} from {returns[0]:.4g}")


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    from mpc_bridge.envs import env_spec

    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6))
    for ax, env in zip(np.atleast_1d(axes), envs):
        tabular = env_spec(env).family == "cliffwalking"  # tabular runs are plotted against episodes
        for r in rows:
            if r["env"] != env:
                continue
            x_key = "episode" if tabular else "step"
            ax.plot([int(c[x_key]) for c in r["_curve"]], [float(c["eval_return_mean"]) for c in r["_curve"]],
                    label=f"{r['method']} (N={r['horizon']})")
        ax.set_title(env)
        ax.set_xlabel("episodes" if tabular else "env steps")
        ax.set_ylabel("greedy evaluation return")
        ax.legend()
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def run_demo(out: str | Path = "runs/demo", seed: int = 0) -> Path:
    """Run the demo and write its files into ``out``.

    Parameters
    ----------
    out : str or path-like, default "runs/demo"
        Output folder.
    seed : int, default 0
        Seed of every part.

    Returns
    -------
    pathlib.Path
        Path of ``summary.md``.
    """
    import torch

    from mpc_bridge.evaluation import markdown_table

    torch.set_num_threads(1)
    out = Path(out)
    t0 = time.perf_counter()
    print("1/3 equ6 vs equ8 on a linear-quadratic problem ...", flush=True)
    lq_results, gap = _lq_comparison(seed)
    print("2/3 classical LinearMPC on CartPole-v1 ...", flush=True)
    cart = _cartpole_classical(seed)
    print("3/3 MPC-RL against its baselines (Cliff Walking, CartPole quick) ...", flush=True)
    runs = _learning_runs(out, seed)
    classical = lq_results + [cart]
    write_csv(out / "classical.csv", [r.summary() for r in classical])
    _plot(runs, out / "learning_curves.png")
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs]
    write_csv(out / "learning.csv", public)
    flat = [f"{r['env']} {r['method']} ({r['learned']})" for r in public if r["learned"] != "yes"]
    cols = list(public[0])
    learn_md = "\n".join(["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                         + ["| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols)
                            + " |" for r in public])
    text = (
        "# mpc-bridge demo\n\n"
        f"Seed {seed}; written by `mpc-bridge demo --out {out}` in {time.perf_counter() - t0:.0f} s.\n\n"
        "## Classical and planned control through one harness\n\n"
        f"{markdown_table(classical)}\n"
        f"First action from x0 = (1, -0.5): |LearnedMPC - LinearMPC| = {gap:.2e} "
        "(equ8 with the true model and the LQR terminal value is equ6).\n\n"
        "## MPC-RL next to its baselines (small budgets: a smoke view, not a study)\n\n"
        f"{learn_md}\n\n"
        + (f"Curves that did not learn at this budget: {', '.join(flat)}.\n\n" if flat else
           "Every curve drawn learns at this budget (its last evaluation beats its first).\n\n")
        + "![learning curves](learning_curves.png)\n"
    )
    atomic_write_text(out / "summary.md", text)
    print(text)
    print(f"report written to {out / 'summary.md'}")
    return out / "summary.md"
