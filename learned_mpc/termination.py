"""Known termination functions of the built-in environments, for imagined model rollouts.

A termination function maps a batch of (predicted) states ``(B, n)`` to a ``(B,)`` bool tensor: true
where the state is terminal. :func:`termination_for` returns the env's function, ``NEVER`` for envs that
never terminate (only truncate), or ``None`` when the env's rule is unknown (then the agent learns a
termination head).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

__all__ = ["TerminationFn", "never", "cartpole", "humanoid", "uav_arrival", "state_box", "termination_for"]

TerminationFn = Callable[[torch.Tensor], torch.Tensor]

_CARTPOLE_X = 2.4
_CARTPOLE_THETA = 12 * 2 * math.pi / 360


def never(states: torch.Tensor) -> torch.Tensor:
    """No state is terminal (Pendulum, the LQ env: they only truncate).

    Parameters
    ----------
    states : torch.Tensor
        ``(B, n)`` states.
    """
    return torch.zeros(states.shape[0], dtype=torch.bool, device=states.device)


def cartpole(states: torch.Tensor) -> torch.Tensor:
    """CartPole's rule: ``|x| > 2.4`` or ``|theta| > 12 degrees`` (state ``x, x_dot, theta, theta_dot``).

    Parameters
    ----------
    states : torch.Tensor
        ``(B, 4)`` states.
    """
    return (states[:, 0].abs() > _CARTPOLE_X) | (states[:, 2].abs() > _CARTPOLE_THETA)


def humanoid(states: torch.Tensor) -> torch.Tensor:
    """Humanoid-v5's default rule: unhealthy when the torso height ``obs[0]`` leaves ``(1.0, 2.0)``.

    Parameters
    ----------
    states : torch.Tensor
        ``(B, 348)`` observations (current positions excluded, so ``obs[0]`` is the torso z).
    """
    z = states[:, 0]
    return (z < 1.0) | (z > 2.0)


def uav_arrival(arrival_distance: float) -> TerminationFn:
    """The UAV env's arrival rule ``|p_e - p_u| < d_com``; ``p_e - p_u`` is ``obs[3:6]`` (equ18).

    Parameters
    ----------
    arrival_distance : float
        The env's ``d_com``.
    """
    d = float(arrival_distance)

    def arrived(states: torch.Tensor) -> torch.Tensor:
        return states[:, 3:6].norm(dim=1) < d

    return arrived


def state_box(low: Any, high: Any) -> TerminationFn:
    """Terminal when the state leaves the box ``[low, high]`` (the LQ env with ``state_bounds="terminate"``).

    Parameters
    ----------
    low, high : array_like
        State bounds (infinite entries allowed).
    """
    lo = torch.as_tensor(np.asarray(low, dtype=np.float32))
    hi = torch.as_tensor(np.asarray(high, dtype=np.float32))

    def outside(states: torch.Tensor) -> torch.Tensor:
        return ((states < lo) | (states > hi)).any(dim=1)

    return outside


def _numpy_rule(rule: Callable[[np.ndarray], Any]) -> TerminationFn:
    def wrapped(states: torch.Tensor) -> torch.Tensor:
        done = np.asarray(rule(states.detach().cpu().numpy().astype(np.float64)), dtype=bool)
        return torch.from_numpy(done.reshape(states.shape[0]))

    return wrapped


def termination_for(env_id: str, env: Any = None) -> TerminationFn | None:
    """The known termination function of an environment, or ``None`` if it has none known.

    Parameters
    ----------
    env_id : str
        Gymnasium id.
    env : gymnasium.Env, optional
        The env instance (the UAV reads its arrival distance from ``env.unwrapped.config``).

    Returns
    -------
    callable or None
        A batched termination function (``never`` for envs that only truncate), or ``None``.
    """
    name = env_id.split(":")[-1]
    if name.startswith("CartPole-") or name.startswith("mpc_bridge/CartPoleContinuous-"):
        return cartpole
    if name.startswith("Pendulum-"):
        return never
    if name.startswith("mpc_bridge/LinearQuadratic-"):
        base = getattr(env, "unwrapped", None)
        low, high = getattr(base, "x_min", None), getattr(base, "x_max", None)
        if low is None or getattr(base, "state_bounds", "terminate") == "clip" or \
                not (np.any(np.isfinite(low)) or np.any(np.isfinite(high))):
            return never
        return state_box(low, high)
    if name == "Humanoid-v5":
        return humanoid
    if name.startswith("mpc_bridge/UAVObstacle-"):
        config = getattr(getattr(env, "unwrapped", None), "config", None)
        if config is None:
            return None
        if not config.collision_terminates:
            return uav_arrival(config.arrival_distance)
        from mpc_bridge.envs.uav import is_terminal  # arrival and collision, recovered from equ18

        return _numpy_rule(lambda obs: is_terminal(obs, config))
    return None
