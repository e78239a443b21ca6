"""DQN and DQN-MPC: one agent, the target computation the only difference.

The training step, the target networks, the model learner and the checkpoints are
:class:`~learned_mpc.agents.base.ValueAgent`'s; this module holds what is DQN's own: the Q network
``s -> Q(s, .)``, the greedy policy, the ``max_a`` bootstrap and ε-greedy exploration.

DQN regresses ``Q(s_k, a_k)`` on the one-step TD target ``r_k + gamma max_a Q^-(s_{k+1}, a)`` (equ2).
DQN-MPC (``use_model=True``, ``horizon=N``) also trains a learned model on every update and, while the
model's held-out error is below ``eps_m``, regresses ``Q(s_{k+n}, a_{k+n})`` for ``n = 0..N-1`` on the
N-step targets of equ12 along a batched model rollout with the greedy online policy
(``a_{k+n} = argmax_a Q(s_{k+n}, a)``), weighted by ``gamma^n`` (equ11); the bootstrap is
``max_a Q^-(s_{k+N}, a)``. See :meth:`~learned_mpc.agents.base.ValueAgent.td_targets` and
:meth:`~learned_mpc.agents.base.ValueAgent.model_targets`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from learned_mpc.agents.base import Networks, ValueAgent
from learned_mpc.agents.common import AgentConfig, Targets, linear_schedule
from learned_mpc.models import mlp
from learned_mpc.termination import TerminationFn
from mpc_bridge.checks import check_positive

__all__ = ["DQNConfig", "DQNAgent", "Targets"]


@dataclass
class DQNConfig(AgentConfig):
    """Settings of DQN / DQN-MPC (the shared fields are documented on :class:`AgentConfig`)."""

    lr: float = 1e-3
    """Adam learning rate of the Q network."""
    target_update_interval: int = 500
    """Update the target network every this many updates."""
    tau: float = 1.0
    """Target update step: 1.0 is a hard copy, below 1 a soft (Polyak) update."""
    eps_start: float = 1.0
    """ε of ε-greedy exploration when learning starts."""
    eps_end: float = 0.05
    """Final ε."""
    eps_decay_steps: int = 10_000
    """Env steps (counted from ``learning_starts``) over which ε decays linearly."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("lr", self.lr)
        check_positive("target_update_interval", self.target_update_interval, integer=True)
        check_positive("eps_decay_steps", self.eps_decay_steps, strict=False, integer=True)
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        for name in ("eps_start", "eps_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")


class DQNAgent(ValueAgent):
    """DQN (``use_model=False``) and DQN-MPC (``use_model=True``) on a discrete action space.

    Parameters
    ----------
    obs_dim : int
        Observation size.
    n_actions : int
        Number of discrete actions.
    config : DQNConfig
        Settings.
    termination_fn : callable, optional
        The env's known termination function for imagined steps; ``None`` learns a termination head.
    seed : int, default 0
        Seeds the agent's own generators (initial weights; see :class:`~learned_mpc.agents.base.ValueAgent`).
    """

    config_class = DQNConfig
    discrete = True
    config: DQNConfig

    def __init__(self, obs_dim: int, n_actions: int, config: DQNConfig,
                 termination_fn: TerminationFn | None = None, seed: int = 0) -> None:
        check_positive("n_actions", n_actions, integer=True)
        self.n_actions = int(n_actions)
        super().__init__(obs_dim, self.n_actions, config, termination_fn, seed)

    def build(self, generator: torch.Generator) -> Networks:
        """The Q network ``s -> Q(s, .)`` (no actor).

        Parameters
        ----------
        generator : torch.Generator
            Draws the initial weights.
        """
        return Networks(mlp(self.obs_dim, self.config.hidden, self.n_actions, generator=generator), self.config.lr)

    @property
    def q(self) -> torch.nn.Module:
        """The Q network (the same object as ``critic``)."""
        return self.critic

    @property
    def q_target(self) -> torch.nn.Module:
        """The target Q network (the same object as ``critic_target``)."""
        return self.critic_target

    @property
    def target_update_interval(self) -> int:
        """Hard target updates every ``config.target_update_interval`` updates (with ``tau = 1``)."""
        return self.config.target_update_interval

    # -- acting --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> int:
        """Greedy action ``argmax_a Q(obs, a)``.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        """
        return int(self.critic(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax(1))

    def epsilon(self, step: int) -> float:
        """ε of the exploration schedule at env step ``step``.

        Parameters
        ----------
        step : int
            Env steps so far.
        """
        cfg = self.config
        return linear_schedule(cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps, max(0, step - cfg.learning_starts))

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> int:
        """ε-greedy action.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        step : int
            Env steps so far (sets ε).
        rng : numpy.random.Generator
            The run's generator.
        """
        if rng.random() < self.epsilon(step):
            return int(rng.integers(self.n_actions))
        return self.act(obs)

    def value(self, states: torch.Tensor) -> torch.Tensor:
        """Batched state value ``V(s) = max_a Q(s, a)``, ``(B, n) -> (B,)`` (a planner's terminal value).

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic(states).max(1).values

    # -- the pieces of the update --------------------------------------------------------------------------
    def imagined_policy(self, states: torch.Tensor) -> torch.Tensor:
        """The online network's greedy actions ``argmax_a Q(s, a)``, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic(states).argmax(1)

    def bootstrap(self, states: torch.Tensor) -> torch.Tensor:
        """Target-network value ``max_a Q^-(s, a)``, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic_target(states).max(1).values

    def q_values(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``Q(s, a)`` of the actions taken, ``(B, n), (B,) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        actions : torch.Tensor
            ``(B,)`` integer actions.
        """
        return self.critic(states).gather(1, actions[:, None])[:, 0]
