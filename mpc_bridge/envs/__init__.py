"""Environments of the toolkit, registered with gymnasium on import of :mod:`mpc_bridge`.

Entry points are strings, so registering imports no environment module: each is imported by
``gymnasium.make`` when first used. What the toolkit knows about each env id (family, known model,
termination, success, constraints, step cap, threshold, parameter scaling) is its
:class:`~mpc_bridge.envs.registry.EnvSpec` in :mod:`mpc_bridge.envs.registry`.
"""

from __future__ import annotations

import gymnasium as gym

from mpc_bridge.envs.control import from_control
from mpc_bridge.envs.registry import (
    EnvSpec,
    env_spec,
    find_env_spec,
    make_env,
    register_env_spec,
    registered_env_ids,
)

__all__ = [
    "ENV_IDS",
    "EnvSpec",
    "env_spec",
    "find_env_spec",
    "from_control",
    "make_env",
    "register_env_spec",
    "register_envs",
    "registered_env_ids",
]

ENV_IDS = {
    "mpc_bridge/UAVObstacle-v0": "mpc_bridge.envs.uav:UAVObstacleEnv",
    "mpc_bridge/LinearQuadratic-v0": "mpc_bridge.envs.linear_quadratic:LinearQuadraticEnv",
    "mpc_bridge/CartPoleContinuous-v0": "mpc_bridge.envs.cartpole_continuous:CartPoleContinuousEnv",
}

#: Episode caps applied by ``gymnasium.make`` (a ``TimeLimit`` wrapper); ``None`` leaves it to the env.
_MAX_EPISODE_STEPS = {
    "mpc_bridge/UAVObstacle-v0": None,  # the env truncates itself at ``config.max_steps``
    "mpc_bridge/LinearQuadratic-v0": None,  # the env truncates itself at its ``max_steps`` argument
    "mpc_bridge/CartPoleContinuous-v0": 500,
}


def register_envs() -> None:
    """Register the project's environments with gymnasium (idempotent); their specs are in the registry."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=entry_point, max_episode_steps=_MAX_EPISODE_STEPS[env_id])
