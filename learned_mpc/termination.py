"""Known termination functions of the environments, for imagined model rollouts: a thin read of the registry.

A termination function maps a batch of (predicted) states ``(B, n)`` to a ``(B,)`` bool batch of the same
kind (numpy or torch): true where the state is terminal. The rules live in :mod:`mpc_bridge.envs.registry`
(one :class:`~mpc_bridge.envs.registry.EnvSpec` per env id); :func:`termination_for` is
``find_env_spec(env_id).termination(env)``, kept so callers need not change. New code should call
``mpc_bridge.envs.env_spec(env_id).termination(env)`` directly.
"""

from __future__ import annotations

from typing import Any

from mpc_bridge.envs.registry import (
    TerminationFn,
    cartpole,
    find_env_spec,
    humanoid,
    never,
    state_box,
    uav_arrival,
)

__all__ = ["TerminationFn", "never", "cartpole", "humanoid", "uav_arrival", "state_box", "termination_for"]


def termination_for(env_id: str, env: Any = None) -> TerminationFn | None:
    """The known termination function of an environment, or ``None`` if it has none known.

    Parameters
    ----------
    env_id : str
        Gymnasium id.
    env : gymnasium.Env, optional
        The env instance (configuration-dependent rules read it: the UAV's ``collision_terminates`` and arrival
        distance, the LQ env's state box).

    Returns
    -------
    callable or None
        A batched termination function (``never`` for envs that only truncate), or ``None`` for an id with no
        registered spec or a spec with no known rule.
    """
    spec = find_env_spec(env_id)
    return None if spec is None else spec.termination(env)
