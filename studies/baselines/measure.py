"""Measure the classical baselines with the evaluation harness and print a markdown table.

Usage::

    python -m studies.baselines.measure [--episodes 100] [--seed 0] [--only NAME ...] [--out DIR]

Names: ``cartpole`` (LinearMPC, bang-bang, CartPole-v1), ``cartpole-continuous`` (LinearMPC on
``mpc_bridge/CartPoleContinuous-v0``), ``pendulum-upright`` (LinearMPC from near upright), ``pendulum-slmpc`` and
``pendulum-nmpc`` (swing-ups from Pendulum-v1's own initial distribution). With ``--out DIR`` it writes
``DIR/baselines.md`` (the table and the command) and ``DIR/baselines.csv`` (one row per episode), atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from mpc_bridge.evaluation import EvaluationResult, markdown_table
from mpc_bridge.io import atomic_write_text, write_csv
from studies.baselines.cartpole import evaluate_cartpole_baseline
from studies.baselines.pendulum import evaluate_pendulum_baseline

__all__ = ["BASELINES", "measure", "main"]

BASELINES: dict[str, Callable[[int, int], EvaluationResult]] = {
    "cartpole": lambda episodes, seed: evaluate_cartpole_baseline(episodes, seed),
    "cartpole-continuous": lambda episodes, seed: evaluate_cartpole_baseline(
        episodes, seed, env_id="mpc_bridge/CartPoleContinuous-v0"
    ),
    "pendulum-upright": lambda episodes, seed: evaluate_pendulum_baseline("linear-upright", episodes, seed),
    "pendulum-slmpc": lambda episodes, seed: evaluate_pendulum_baseline("slmpc-swingup", episodes, seed),
    "pendulum-nmpc": lambda episodes, seed: evaluate_pendulum_baseline("nmpc-swingup", episodes, seed),
}
"""Name -> ``f(episodes, seed) -> EvaluationResult``."""

COLUMNS = (
    "label",
    "env",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "success_rate",
    "compute_ms_median",
    "compute_ms_p95",
)


def measure(
    names: Sequence[str], episodes: int = 100, seed: int = 0, *, verbose: bool = True
) -> list[EvaluationResult]:
    """Run the named baselines.

    Parameters
    ----------
    names : sequence of str
        Keys of :data:`BASELINES`.
    episodes : int, default 100
        Episodes per baseline.
    seed : int, default 0
        Evaluation seed.
    verbose : bool, default True
        Print one line per finished baseline to stderr.

    Returns
    -------
    list of EvaluationResult
        In the order of ``names``.
    """
    unknown = [n for n in names if n not in BASELINES]
    if unknown:
        raise ValueError(f"names must be among {sorted(BASELINES)}, got {unknown}")
    out = []
    for name in names:
        t0 = time.perf_counter()
        res = BASELINES[name](episodes, seed)
        if verbose:
            s = res.summary()
            print(
                f"{name}: return {s['return_mean']:.2f} +- {s['return_std']:.2f}, success {s['success_rate']:.2f}, "
                f"{time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
            )
        out.append(res)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (see the module docstring).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments; default ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(prog="python -m studies.baselines.measure", description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per baseline (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    parser.add_argument("--only", nargs="+", choices=sorted(BASELINES), help="baselines to run (default all)")
    parser.add_argument("--out", type=Path, help="folder for baselines.md and baselines.csv")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    names = args.only or list(BASELINES)
    results = measure(names, args.episodes, args.seed)
    table = markdown_table(results, COLUMNS)
    command = "python -m studies.baselines.measure " + " ".join(argv if argv is not None else sys.argv[1:])
    print(table)
    if args.out is not None:
        rows = [dict(row, baseline=name) for name, res in zip(names, results) for row in res.to_rows()]
        write_csv(args.out / "baselines.csv", rows)
        atomic_write_text(args.out / "baselines.md", f"Command: `{command.strip()}`\n\n{table}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
