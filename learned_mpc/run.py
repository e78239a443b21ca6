"""One entry point for a training run: a function of its options and seed.

A run writes ``eval.csv``, ``episodes.csv`` and ``config.json`` into ``options.out``, checkpoints while it
runs and resumes from its last checkpoint when started again on the same folder (however the folder is
spelled); ``summary.json`` marks it done (see :mod:`mpc_bridge.runs`, the one run lifecycle of the deep and
the tabular loops). The CLI (``mpc-bridge train``) and the study runner both call :func:`train`.

:class:`TrainOptions` and the algorithm lists live in the leaf module :mod:`learned_mpc.options` and are
re-exported here.
"""

from __future__ import annotations

from typing import Any

from learned_mpc.options import ALGOS, DEEP_ALGOS, TABULAR_ALGOS, TrainOptions

__all__ = ["TrainOptions", "train", "TABULAR_ALGOS", "DEEP_ALGOS", "ALGOS"]


def train(options: TrainOptions, *, stop_after_checkpoints: int | None = None) -> dict[str, Any]:
    """Run (or resume, or return the finished) training run and return its summary.

    Parameters
    ----------
    options : TrainOptions
        The run's options.
    stop_after_checkpoints : int, optional
        Test hook: raise :class:`mpc_bridge.runs.RunKilled` right after this many checkpoints of this call, as
        if the process had been killed there (a later call resumes).

    Returns
    -------
    dict
        Summary of the run (final, best and mean evaluation return, first reach / first hold of the env's
        threshold, steps, episodes, ``wall_time_s`` over every session, output paths); the contents of its
        ``summary.json``.
    """
    if not isinstance(options, TrainOptions):
        raise ValueError(f"options must be a learned_mpc.options.TrainOptions, got {type(options).__name__}")
    if options.algo in TABULAR_ALGOS:
        from learned_mpc.tabular.training import train_tabular

        return train_tabular(options, stop_after_checkpoints=stop_after_checkpoints)
    from learned_mpc.training import train_deep

    return train_deep(options, stop_after_checkpoints=stop_after_checkpoints)
