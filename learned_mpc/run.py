"""One entry point for a training run: a function of its options and seed.

A run writes ``eval.csv``, ``episodes.csv`` and ``config.json`` into ``options.out``, checkpoints while it
runs and resumes from its last checkpoint when started again on the same folder. The CLI
(``mpc-bridge train``) and the study runner both call :func:`train`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_bridge.checks import check_choice, check_positive

__all__ = ["TrainOptions", "train", "TABULAR_ALGOS", "DEEP_ALGOS", "ALGOS"]

TABULAR_ALGOS = ("q-learning", "n-step-td", "dyna-q", "dyna-mpc")
DEEP_ALGOS = ("dqn", "dqn-mpc", "ddpg", "ddpg-mpc")
ALGOS = TABULAR_ALGOS + DEEP_ALGOS


@dataclass
class TrainOptions:
    """What a training run is: everything that determines its result."""

    env_id: str
    """Gymnasium id of the environment, e.g. ``"CartPole-v1"`` or ``"mpc_bridge/UAVObstacle-v0"``."""
    algo: str
    """One of :data:`ALGOS`."""
    out: Path
    """Run folder: ``eval.csv``, ``episodes.csv``, ``config.json`` and checkpoints are written here."""
    horizon: int | None = None
    """Model horizon N of the multi-step target (equ12) or n of n-step TD; ``None``: the algorithm's default."""
    model: str = "separate"
    """Learned model kind: ``"separate"`` (P_θ and R_τ, equ17) or ``"joint"`` (PR_ψ, equ71)."""
    buffer_size: int | None = None
    """Replay buffer capacity; ``None``: the preset's."""
    steps: int | None = None
    """Budget in environment steps (exclusive with ``episodes``)."""
    episodes: int | None = None
    """Budget in episodes (exclusive with ``steps``)."""
    seed: int = 0
    """Seed of everything random in the run: same seed, same CSVs."""
    preset: str = "tuned"
    """Hyper-parameter preset: ``"paper"`` (the paper's Table 1) or ``"tuned"``."""
    quick: bool = False
    """Use the small ``--quick`` budget and networks (minutes; used by tests)."""
    eval_every: int | None = None
    """Evaluate every this many env steps (deep agents) or episodes (tabular); ``None``: preset's."""
    eval_episodes: int | None = None
    """Deterministic evaluation episodes per evaluation point; ``None``: preset's."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config fields to override, by name (the agent's config dataclass validates them)."""
    progress: bool = True
    """Show a progress bar."""
    resume: bool = True
    """Resume from the folder's checkpoint if there is one (a finished run is not rerun)."""

    def __post_init__(self) -> None:
        check_choice("algo", self.algo, ALGOS)
        check_choice("model", self.model, ("separate", "joint"))
        check_choice("preset", self.preset, ("paper", "tuned"))
        self.out = Path(self.out)
        if self.horizon is not None:
            check_positive("horizon", self.horizon, integer=True)
        if self.steps is not None and self.episodes is not None:
            raise ValueError("give at most one of steps and episodes")
        for name in ("buffer_size", "steps", "episodes", "eval_every", "eval_episodes"):
            value = getattr(self, name)
            if value is not None:
                check_positive(name, value, integer=True)
        if not isinstance(self.overrides, dict):
            raise ValueError(f"overrides must be a dict, got {type(self.overrides).__name__}")


def train(options: TrainOptions) -> dict[str, Any]:
    """Run (or resume) one training run and return its summary.

    Parameters
    ----------
    options : TrainOptions
        The run's options.

    Returns
    -------
    dict
        Summary of the run (final evaluation return, steps, wall time, output paths).
    """
    if options.algo in TABULAR_ALGOS:
        from learned_mpc.tabular.training import train_tabular

        return train_tabular(options)
    from learned_mpc.training import train_deep

    return train_deep(options)
