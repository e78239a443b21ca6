"""Classical baseline for CartPole: linear MPC on the upright linearisation.

:class:`linear_mpc.LinearMPC` on the exact discrete-time Jacobians of CartPole-v1's Euler step at the upright
equilibrium (:func:`mpc_bridge.dynamics.cartpole.linearize`), DARE terminal cost, force bounded to
``[-10, 10]`` N. On ``CartPole-v1`` the planned force is applied as its sign (bang-bang,
:class:`mpc_bridge.adapters.BangBang`: ``u >= 0`` pushes right); on ``mpc_bridge/CartPoleContinuous-v0`` it is
applied as is. Success is an episode that reaches the 500-step time limit (return 500).

Run ``python -m studies.baselines.measure`` for the 100-episode numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from linear_mpc import LinearMPC
from mpc_bridge.adapters import BangBang, ClipToBox, PolicyController
from mpc_bridge.checks import check_choice, check_positive, reject_unknown
from mpc_bridge.dynamics import cartpole
from mpc_bridge.envs import env_spec, make_env
from mpc_bridge.evaluation import EpisodeRecord, EvaluationResult, evaluate

__all__ = ["CartPoleMPCSettings", "make_cartpole_mpc", "evaluate_cartpole_baseline", "balanced_full_episode", "ENV_IDS"]

ENV_IDS = ("CartPole-v1", "mpc_bridge/CartPoleContinuous-v0")
"""Envs the baseline runs in: the discrete one (bang-bang) and the continuous-force variant."""


@dataclass(frozen=True)
class CartPoleMPCSettings:
    """Settings of the CartPole linear MPC (validated on construction)."""

    horizon: int = 20
    """Prediction horizon ``N`` (steps of 0.02 s)."""
    state_weights: tuple[float, float, float, float] = (1.0, 1.0, 10.0, 1.0)
    """Diagonal of ``G`` on (position, velocity, angle, angular velocity)."""
    input_weight: float = 0.1
    """``E`` on the force (N^-2)."""
    force_bound: float = 10.0
    """Input bound ``|u| <= force_bound`` in N (the env's force magnitude)."""
    solver: str = "osqp"
    """LinearMPC backend: ``"osqp"``, ``"daqp"`` or ``"casadi"``."""

    def __post_init__(self) -> None:
        check_positive("horizon", self.horizon, integer=True)
        w = np.asarray(self.state_weights, dtype=float)
        if w.shape != (4,) or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"state_weights must be 4 non-negative numbers, got {self.state_weights!r}")
        check_positive("input_weight", self.input_weight)
        check_positive("force_bound", self.force_bound)
        check_choice("solver", self.solver, ("osqp", "daqp", "casadi"))


def _discrete(env_id: str) -> bool:
    """Whether the env takes a discrete push (bang-bang) rather than a force, read from its action space."""
    env = make_env(env_id)
    try:
        return isinstance(env.action_space, gym.spaces.Discrete)
    finally:
        env.close()


def make_cartpole_mpc(
    settings: CartPoleMPCSettings | None = None, *, env_id: str = "CartPole-v1", **kwargs
) -> PolicyController:
    """The linear MPC as a :class:`~mpc_bridge.controller.Controller` for a CartPole env.

    Parameters
    ----------
    settings : CartPoleMPCSettings, optional
        Weights, horizon and backend; default :class:`CartPoleMPCSettings()`.
    env_id : {"CartPole-v1", "mpc_bridge/CartPoleContinuous-v0"}, default "CartPole-v1"
        Target env: bang-bang action map for the discrete env, clipping to ``[-10, 10]`` for the continuous one.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    PolicyController
        ``act(obs)`` returns the env action; ``.policy`` is the :class:`linear_mpc.LinearMPC`.
    """
    reject_unknown("make_cartpole_mpc", kwargs)
    s = settings or CartPoleMPCSettings()
    check_choice("env_id", env_id, ENV_IDS)
    A, B = cartpole.linearize()
    mpc = LinearMPC(
        (A, B),
        np.diag(np.asarray(s.state_weights, dtype=float)),
        np.array([[s.input_weight]]),
        s.horizon,
        P="dare",
        u_min=-s.force_bound,
        u_max=s.force_bound,
        solver=s.solver,
    )
    action_map = BangBang() if _discrete(env_id) else ClipToBox([-10.0], [10.0], dtype=np.float32)
    return PolicyController(mpc, obs_to_state=cartpole.obs_to_state, action_map=action_map)


def balanced_full_episode(episode: EpisodeRecord) -> bool:
    """Success of a CartPole-v1 episode: it ran to the 500-step limit without terminating (return 500).

    The registry's rule (``env_spec(env_id).success``: ran to the env's own time limit) is the same on
    CartPole-v1 and holds for CartPole-v0's 200 steps too; this one is kept for callers that pass it.

    Parameters
    ----------
    episode : EpisodeRecord
        A finished episode.

    Returns
    -------
    bool
        ``True`` when the pole stayed up and the cart on the track for all 500 steps.
    """
    return (not episode.terminated) and episode.length >= 500


def evaluate_cartpole_baseline(
    episodes: int = 100,
    seed: int = 0,
    settings: CartPoleMPCSettings | None = None,
    *,
    env_id: str = "CartPole-v1",
    **kwargs,
) -> EvaluationResult:
    """Evaluate the CartPole linear MPC from the env's own initial distribution.

    Parameters
    ----------
    episodes : int, default 100
        Number of episodes.
    seed : int, default 0
        Evaluation seed (see :func:`mpc_bridge.evaluation.evaluate`).
    settings : CartPoleMPCSettings, optional
        Controller settings.
    env_id : {"CartPole-v1", "mpc_bridge/CartPoleContinuous-v0"}, default "CartPole-v1"
        Env to run in.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    EvaluationResult
        Success is the registry's rule, ``env_spec(env_id).success`` (ran to the 500-step time limit).
    """
    reject_unknown("evaluate_cartpole_baseline", kwargs)
    ctrl = make_cartpole_mpc(settings, env_id=env_id)
    label = "LinearMPC (bang-bang)" if _discrete(env_id) else "LinearMPC (continuous force)"
    return evaluate(ctrl, env_id, episodes=episodes, seed=seed, success_fn=env_spec(env_id).success, label=label)
