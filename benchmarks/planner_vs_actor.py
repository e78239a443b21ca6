"""Pendulum-v1: a trained DDPG-MPC agent's actor against the planner over its own learned model (equ8).

For each seed a DDPG-MPC checkpoint (``mpc-bridge train --env Pendulum-v1 --algo ddpg-mpc --horizon 2``) is
trained if its run folder has none, then evaluated twice with :func:`mpc_bridge.evaluation.evaluate` on the
same episode seeds: the actor alone, and :meth:`learned_mpc.planner.LearnedMPC.from_checkpoint`, which plans
over the agent's learned model and reward with terminal value ``Q(s_N, pi(s_N))`` and the actor as warm start.
A planner with the exact Pendulum model (N = 20, CEM 256x5, no terminal value) is a reference row.

Run (trains the missing checkpoints one after the other, then writes the "planner_vs_actor" section)::

    /work/venv/bin/python benchmarks/planner_vs_actor.py --runs runs/planner/pendulum-ddpg-mpc-N2 --steps 10000
    /work/venv/bin/python benchmarks/planner_vs_actor.py --quick    # smoke run, prints only
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

from learned_mpc.planner import LearnedMPC  # noqa: E402
from learned_mpc.run import TrainOptions, train  # noqa: E402
from learned_mpc.training import load_agent  # noqa: E402
from mpc_bridge.adapters import PolicyController  # noqa: E402
from mpc_bridge.dynamics import pendulum
from mpc_bridge.evaluation import evaluate  # noqa: E402

ENV = "Pendulum-v1"


def pendulum_step(s, a):
    """Pendulum-v1's exact step on observations ``(cos th, sin th, th_dot)``, batched torch: ``(s', r)``
    (the known model of :mod:`mpc_bridge.dynamics.pendulum`)."""
    return pendulum.step_obs(s, a), pendulum.reward_obs(s, a)


def _fmt(summary):
    return f"{summary['return_mean']:.1f} ± {summary['return_std']:.1f}"


def main(argv=None) -> int:
    """Train what is missing, evaluate actor and planner, write the section unless ``--quick``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", default="runs/planner/pendulum-ddpg-mpc-N2", help="folder of the seed runs")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=10_000, help="training budget of a missing run")
    parser.add_argument("--train-horizon", type=int, default=2, help="N of the DDPG-MPC target (equ12)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[3], help="planning horizons to evaluate")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--elites", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--method", default="cem", choices=["cem", "mppi"])
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per controller")
    parser.add_argument("--eval-seed", type=int, default=1000)
    parser.add_argument("--no-reference", action="store_true", help="skip the exact-model planner row")
    parser.add_argument("--quick", action="store_true", help="one seed, a tiny budget, print only")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.quick:
        args.seeds, args.steps, args.episodes, args.runs = [0], 1200, 2, "runs/planner/quick"

    runs = Path(args.runs)
    settings = dict(samples=args.samples, elites=args.elites, iterations=args.iterations, method=args.method)
    per_seed, pooled = [], {}
    for seed in args.seeds:
        run_dir = runs / f"seed{seed}"
        if not (run_dir / "summary.json").exists():
            t0 = time.perf_counter()
            train(TrainOptions(env_id=ENV, algo="ddpg-mpc", horizon=args.train_horizon, steps=args.steps, seed=seed,
                               out=run_dir, progress=False))
            print(f"trained seed {seed} in {time.perf_counter() - t0:.0f} s", flush=True)
        agent = load_agent(run_dir)
        results = {"actor": evaluate(PolicyController(agent), ENV, args.episodes, args.eval_seed, label="actor")}
        cpu = {"actor": float("nan")}
        for N in args.horizons:
            planner = LearnedMPC.from_checkpoint(run_dir, N, seed=seed, **settings)
            results[f"planner N={N}"] = evaluate(planner, ENV, args.episodes, args.eval_seed, label=f"planner N={N}")
            cpu[f"planner N={N}"] = 1e3 * float(np.median(planner.cpu_times))
        row = {"seed": seed}
        for name, res in results.items():
            s = res.summary()
            s["cpu_ms_median"] = cpu[name]
            row[name] = s
            pooled.setdefault(name, []).append(res.returns)
            print(f"seed {seed} {name:14s} return {_fmt(s):>16s}  compute {s['compute_ms_median']:.2f} ms/step",
                  flush=True)
        per_seed.append(row)

    reference = None
    if not args.no_reference:
        import gymnasium as gym

        space = gym.make(ENV).action_space
        exact = LearnedMPC(pendulum_step, None, lambda s: torch.zeros(s.shape[0]), 20, space, seed=0, samples=256,
                           elites=32, iterations=5)
        reference = evaluate(exact, ENV, args.episodes, args.eval_seed, label="exact").summary()
        reference["cpu_ms_median"] = 1e3 * float(np.median(exact.cpu_times))
        print(f"exact-model planner N=20: {_fmt(reference)}  compute {reference['compute_ms_median']:.2f} ms/step, "
              f"CPU {reference['cpu_ms_median']:.2f} ms/step")

    names = list(pooled)
    overall = {}
    for name in names:
        means = np.array([row[name]["return_mean"] for row in per_seed])
        allr = np.concatenate(pooled[name])
        ms = np.median([row[name]["compute_ms_median"] for row in per_seed])
        cms = np.median([row[name]["cpu_ms_median"] for row in per_seed])
        overall[name] = (means.mean(), means.std(), allr.mean(), allr.std(), ms, cms)
        print(f"overall {name:14s} mean of seed means {means.mean():.1f} ± {means.std():.1f} (across seeds); "
              f"all {allr.size} episodes {allr.mean():.1f} ± {allr.std():.1f}; compute {ms:.2f} ms/step")
    if args.quick:
        return 0

    cmd = "/work/venv/bin/python benchmarks/planner_vs_actor.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "## planner_vs_actor: DDPG-MPC actor vs the planner over its learned model (Pendulum-v1)",
        "",
        f"Command: `{cmd.strip()}`. Machine: {machine_line()}, one torch thread; load average at the end "
        f"{os.getloadavg()[0]:.1f} (shared machine: compute times are indicative).",
        "",
        f"Checkpoints: `mpc-bridge train --env {ENV} --algo ddpg-mpc --horizon {args.train_horizon} "
        f"--steps {args.steps} --seed K` (tuned preset). Each controller: {args.episodes} deterministic episodes, "
        f"evaluation seed {args.eval_seed} (the same episodes for every controller). Planner: "
        f"`LearnedMPC.from_checkpoint(run, N, method={args.method!r}, samples={args.samples}, "
        f"elites={args.elites}, iterations={args.iterations})`: learned model and reward, terminal "
        "`Q(s_N, pi(s_N))`, gamma of the agent, actor warm start. Return: mean ± std over episodes.",
        "",
        "| seed | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for row in per_seed:
        lines.append(f"| {row['seed']} | " + " | ".join(_fmt(row[n]) for n in names) + " |")
    lines.append("| mean of seed means ± std across seeds | "
                 + " | ".join(f"{overall[n][0]:.1f} ± {overall[n][1]:.1f}" for n in names) + " |")
    lines.append(f"| all {len(per_seed) * args.episodes} episodes | "
                 + " | ".join(f"{overall[n][2]:.1f} ± {overall[n][3]:.1f}" for n in names) + " |")
    lines.append("| wall ms/step (median, harness) | " + " | ".join(f"{overall[n][4]:.2f}" for n in names) + " |")
    lines.append("| CPU ms/step (median, planner's thread) | "
                 + " | ".join("-" if np.isnan(overall[n][5]) else f"{overall[n][5]:.2f}" for n in names) + " |")
    if reference is not None:
        lines += ["", f"Reference: the planner with the exact Pendulum model (N = 20, CEM 256x5, no terminal value) "
                      f"on the same episodes: {_fmt(reference)}, {reference['compute_ms_median']:.2f} ms/step wall, "
                      f"{reference['cpu_ms_median']:.2f} ms/step CPU."]
    update_section("planner_vs_actor", "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
