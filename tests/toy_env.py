"""A toy environment registered through the env registry: one module plus one registration.

``toy/Reach-v0`` (discrete actions) and ``toy/ReachContinuous-v0`` (a ``Box([-1], [1])`` action): a point on a
line starts at ``x0 ~ U(-0.5, 0.5)`` and moves by ``0.1 a`` per step (``a = -1, +1`` for actions 0, 1, or the
clipped continuous action); ``x >= 1`` terminates. Reward ``-0.1`` per step, ``0`` on the arriving step, so the
best return from ``x0`` is ``-0.1 (ceil((1 - x0) / 0.1) - 1)``, at least ``-1.4``: the registered threshold is
``-1.5``. A 50-step ``TimeLimit`` truncates. Observation ``(x,)`` float32.

Reusable by any test: ``register_toy()`` (idempotent) registers both ids with gymnasium and the registry.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.envs import EnvSpec, register_env_spec

TOY_ID = "toy/Reach-v0"
TOY_CONTINUOUS_ID = "toy/ReachContinuous-v0"
GOAL = 1.0
STEP = 0.1
MAX_EPISODE_STEPS = 50
THRESHOLD = -1.5


class ToyReachEnv(gym.Env):
    """Move a point on a line to ``x >= 1`` (see the module docstring).

    Parameters
    ----------
    continuous : bool, default False
        ``Box([-1], [1])`` action instead of ``Discrete(2)``.
    render_mode : None
        No rendering.
    """

    metadata = {"render_modes": []}

    def __init__(self, continuous: bool = False, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None, got {render_mode!r}")
        self.continuous = bool(continuous)
        self.render_mode = None
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
        self.action_space = (
            gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32) if self.continuous else gym.spaces.Discrete(2)
        )
        self.x: float | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Draw ``x0 ~ U(-0.5, 0.5)``."""
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Move by ``0.1 a``; ``x >= 1`` terminates."""
        if self.x is None:
            raise RuntimeError("call reset() before step()")
        if self.continuous:
            a = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -1.0, 1.0))
        else:
            a = 1.0 if int(action) == 1 else -1.0
        self.x = float(np.clip(self.x + STEP * a, -10.0, 10.0))
        obs = np.array([self.x], dtype=np.float32)
        terminated = bool(obs[0] >= GOAL)
        return obs, 0.0 if terminated else -STEP, terminated, False, {}


def reached(states: Any) -> Any:
    """The toy's termination rule, batched and array-agnostic: ``(B, 1)`` states to ``(B,)`` bool."""
    return states[..., 0] >= GOAL


def _termination(env: Any) -> Any:
    return reached


def _success(ep: Any) -> bool:
    return bool(ep.terminated)


TOY_SPEC = EnvSpec(
    id=TOY_ID, family="generic", threshold=THRESHOLD, termination_factory=_termination, success_fn=_success,
    constraint_notes="none", notes="test toy: reach x >= 1",
)
TOY_CONTINUOUS_SPEC = EnvSpec(
    id=TOY_CONTINUOUS_ID, family="generic", threshold=THRESHOLD, termination_factory=_termination,
    success_fn=_success, constraint_notes="|a| <= 1 (the env clips)", notes="test toy: reach x >= 1",
)


def register_toy() -> tuple[EnvSpec, EnvSpec]:
    """Register both toy ids with gymnasium and the env registry (idempotent).

    Returns
    -------
    tuple of EnvSpec
        The discrete and the continuous spec.
    """
    register_env_spec(TOY_SPEC, entry_point=ToyReachEnv, max_episode_steps=MAX_EPISODE_STEPS)
    register_env_spec(
        TOY_CONTINUOUS_SPEC,
        entry_point=lambda **kw: ToyReachEnv(continuous=True, **kw),
        max_episode_steps=MAX_EPISODE_STEPS,
    )
    return TOY_SPEC, TOY_CONTINUOUS_SPEC
