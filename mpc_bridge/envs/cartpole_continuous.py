"""``mpc_bridge/CartPoleContinuous-v0``: CartPole-v1 with a continuous force.

The physics, termination rule (``|x| > 2.4`` or ``|theta| > 12 deg``), initial distribution (uniform on
``(-0.05, 0.05)^4``, ``reset(options={"low": .., "high": ..})`` as in CartPole-v1) and reward (``+1`` per step,
including the terminating step) are CartPole-v1's; the action is a ``Box([-10], [10])`` force in newtons,
applied as is. Out-of-range forces are **clipped** to ``[-10, 10]`` (``info["force"]`` is the applied force);
a wrong shape or a non-finite force raises ``ValueError``. The registration adds a 500-step ``TimeLimit``.

The update is :func:`mpc_bridge.dynamics.cartpole.step`, which reproduces CartPole-v1's exactly for
``+-10`` N (tested), so a continuous controller and a bang-bang one see the same plant.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import logger, spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from mpc_bridge.dynamics import cartpole as model

__all__ = ["CartPoleContinuousEnv"]


class CartPoleContinuousEnv(CartPoleEnv):
    """CartPole-v1 dynamics with a continuous force action in ``[-10, 10]`` N.

    Parameters
    ----------
    render_mode : {None, "human", "rgb_array"}, optional
        As CartPole-v1 (needs pygame for rendering).
    sutton_barto_reward : bool, default False
        As CartPole-v1: reward 0 per step and -1 at termination.
    """

    def __init__(self, render_mode: str | None = None, sutton_barto_reward: bool = False) -> None:
        super().__init__(sutton_barto_reward=sutton_barto_reward, render_mode=render_mode)
        self.action_space = spaces.Box(-self.force_mag, self.force_mag, shape=(1,), dtype=np.float32)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply a force (clipped to ``[-10, 10]`` N) for one step of ``tau = 0.02`` s.

        Parameters
        ----------
        action : array_like
            Force in N, shape ``(1,)`` (a scalar is accepted).

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)`` with ``info["force"]``.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=float)
        if a.ndim == 0:
            a = a.reshape(1)
        if a.shape != (1,):
            raise ValueError(f"action must have shape (1,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action must be a finite force")
        force = float(np.clip(a[0], -self.force_mag, self.force_mag))
        self.state = np.asarray(model.step(np.asarray(self.state, dtype=float), force, params=self), dtype=float)
        x, _, theta, _ = self.state
        terminated = bool(
            x < -self.x_threshold
            or x > self.x_threshold
            or theta < -self.theta_threshold_radians
            or theta > self.theta_threshold_radians
        )
        if not terminated:
            reward = 0.0 if self._sutton_barto_reward else 1.0
        elif self.steps_beyond_terminated is None:
            self.steps_beyond_terminated = 0
            reward = -1.0 if self._sutton_barto_reward else 1.0
        else:
            if self.steps_beyond_terminated == 0:
                logger.warn("step() called after termination; call reset() first, later steps are undefined")
            self.steps_beyond_terminated += 1
            reward = -1.0 if self._sutton_barto_reward else 0.0
        if self.render_mode == "human":
            self.render()
        return np.array(self.state, dtype=np.float32), reward, terminated, False, {"force": force}
