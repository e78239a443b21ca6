"""The one interface that classical and learned controllers share."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """A feedback policy that acts in a gymnasium environment.

    Both ``linear_mpc`` controllers and ``learned_mpc`` agents and planners implement it, so the
    evaluation harness (:mod:`mpc_bridge.evaluation`) runs them side by side.

    Methods
    -------
    reset(seed=None)
        Forget episode state (warm starts, last plan, last input); ``seed`` seeds any randomness the
        controller has (a sampling planner, exploration noise).
    act(obs)
        Return the action for observation ``obs`` as a numpy array (or an integer for a discrete space).
    """

    def reset(self, seed: int | None = None) -> None:  # pragma: no cover - protocol
        ...

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - protocol
        ...
