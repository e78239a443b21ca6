"""DDPG and DDPG-MPC: one agent, the target computation the only difference.

The training step, the target networks, the model learner and the checkpoints are
:class:`~learned_mpc.agents.base.ValueAgent`'s; this module holds what is DDPG's own: the actor and critic,
the ``Q^-(s, pi^-(s))`` bootstrap, the smoothed imagined policy, the actor step and Gaussian exploration.

DDPG regresses ``Q(s_k, a_k)`` on ``r_k + gamma Q^-(s_{k+1}, pi^-(s_{k+1}))`` and trains the actor on
``-Q(s, pi(s))`` over real states (equ23). DDPG-MPC (``use_model=True``, ``horizon=N``) also trains a learned
model at every update and, while its held-out error is below ``eps_m``, regresses
``Q(s_{k+n}, a_{k+n})``, ``n = 0..N-1``, on the N-step targets of equ12 along a batched model rollout, with
``gamma^n`` weights (equ11); the bootstrap is ``Q^-(s_{k+N}, pi^-(s_{k+N}))``. The imagined actions are the
online actor's with clipped Gaussian smoothing noise (``imagined_noise``), clipped to the bounds, so the
regression does not chase a saturated actor (the noise comes from the agent's own generator). See
:meth:`~learned_mpc.agents.base.ValueAgent.td_targets` and :meth:`~learned_mpc.agents.base.ValueAgent.model_targets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from learned_mpc.agents.base import Networks, ValueAgent
from learned_mpc.agents.common import AgentConfig, check_sizes, linear_schedule
from learned_mpc.models import mlp
from learned_mpc.termination import TerminationFn
from mpc_bridge.checks import check_positive

__all__ = ["DDPGConfig", "DDPGAgent", "Actor", "Critic"]


@dataclass
class DDPGConfig(AgentConfig):
    """Settings of DDPG / DDPG-MPC (the shared fields are documented on :class:`AgentConfig`)."""

    actor_lr: float = 1e-3
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    tau: float = 0.005
    """Polyak step of the target networks (1.0: hard copy every update)."""
    actor_hidden: tuple[int, ...] | None = None
    """Hidden sizes of the actor; ``None``: the same as ``hidden``."""
    exploration_noise: float = 0.1
    """Std of the Gaussian exploration noise, as a fraction of the action half-range."""
    noise_final: float | None = None
    """Exploration noise after ``noise_decay_steps`` (linear decay); ``None``: constant noise."""
    noise_decay_steps: int = 0
    """Env steps (from ``learning_starts``) of the noise decay."""
    imagined_noise: float = 0.1
    """Std of the smoothing noise on imagined actions, as a fraction of the action half-range."""
    imagined_noise_clip: float = 0.3
    """Clip of the smoothing noise, as a fraction of the action half-range."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("actor_lr", self.actor_lr)
        check_positive("critic_lr", self.critic_lr)
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if self.actor_hidden is not None:
            self.actor_hidden = check_sizes("actor_hidden", self.actor_hidden)
        for name in ("exploration_noise", "imagined_noise", "imagined_noise_clip"):
            check_positive(name, getattr(self, name), strict=False)
        if self.noise_final is not None:
            check_positive("noise_final", self.noise_final, strict=False)
        check_positive("noise_decay_steps", self.noise_decay_steps, strict=False, integer=True)


class Actor(nn.Module):
    """Deterministic policy ``pi(s) = centre + half_range * tanh(mlp(s))``.

    Parameters
    ----------
    obs_dim : int
        Observation size.
    low, high : numpy.ndarray
        Action bounds.
    hidden : tuple of int
        Hidden layer sizes.
    generator : torch.Generator, optional
        Draws the initial weights; ``None``: the process-wide torch RNG.
    """

    def __init__(self, obs_dim: int, low: np.ndarray, high: np.ndarray, hidden: tuple[int, ...], *,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, len(low), generator=generator)
        self.register_buffer("centre", torch.as_tensor((high + low) / 2, dtype=torch.float32))
        self.register_buffer("half_range", torch.as_tensor((high - low) / 2, dtype=torch.float32))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Actions for a batch of states ``(B, n) -> (B, m)``.

        Parameters
        ----------
        s : torch.Tensor
            States.
        """
        return self.centre + self.half_range * torch.tanh(self.net(s))


class Critic(nn.Module):
    """Action value ``Q(s, a)`` on the concatenated input.

    Parameters
    ----------
    obs_dim, action_dim : int
        Sizes.
    hidden : tuple of int
        Hidden layer sizes.
    generator : torch.Generator, optional
        Draws the initial weights; ``None``: the process-wide torch RNG.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], *,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.net = mlp(obs_dim + action_dim, hidden, 1, generator=generator)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``Q(s, a)`` as ``(B,)``.

        Parameters
        ----------
        s, a : torch.Tensor
            ``(B, n)`` states and ``(B, m)`` actions.
        """
        return self.net(torch.cat([s, a], dim=-1))[:, 0]


class DDPGAgent(ValueAgent):
    """DDPG (``use_model=False``) and DDPG-MPC (``use_model=True``) on a box action space.

    Parameters
    ----------
    obs_dim : int
        Observation size.
    low, high : array_like
        Finite action bounds.
    config : DDPGConfig
        Settings.
    termination_fn : callable, optional
        The env's known termination function for imagined steps; ``None`` learns a termination head.
    seed : int, default 0
        Seeds the agent's own generators (initial weights, smoothing noise; see
        :class:`~learned_mpc.agents.base.ValueAgent`).
    """

    config_class = DDPGConfig
    discrete = False
    config: DDPGConfig

    def __init__(self, obs_dim: int, low: Any, high: Any, config: DDPGConfig,
                 termination_fn: TerminationFn | None = None, seed: int = 0) -> None:
        low, high = np.asarray(low, dtype=np.float64).ravel(), np.asarray(high, dtype=np.float64).ravel()
        if low.shape != high.shape or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))) \
                or np.any(low >= high):
            raise ValueError("low and high must be finite action bounds of one shape with low < high")
        self.low, self.high = low, high
        self._low_t = torch.as_tensor(low, dtype=torch.float32)
        self._high_t = torch.as_tensor(high, dtype=torch.float32)
        super().__init__(obs_dim, len(low), config, termination_fn, seed)

    def build(self, generator: torch.Generator) -> Networks:
        """The actor (first) and the critic.

        Parameters
        ----------
        generator : torch.Generator
            Draws the initial weights.
        """
        cfg = self.config
        actor = Actor(self.obs_dim, self.low, self.high, cfg.actor_hidden or cfg.hidden, generator=generator)
        critic = Critic(self.obs_dim, self.action_dim, cfg.hidden, generator=generator)
        return Networks(critic, cfg.critic_lr, actor, cfg.actor_lr)

    # -- acting --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action ``pi(obs)``.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        """
        return self.actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy().astype(np.float64)

    def noise_scale(self, step: int) -> float:
        """Exploration noise (fraction of the half-range) at env step ``step``.

        Parameters
        ----------
        step : int
            Env steps so far.
        """
        cfg = self.config
        if cfg.noise_final is None:
            return cfg.exploration_noise
        return linear_schedule(cfg.exploration_noise, cfg.noise_final, cfg.noise_decay_steps,
                               max(0, step - cfg.learning_starts))

    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> np.ndarray:
        """``pi(obs)`` plus Gaussian noise, clipped to the bounds.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        step : int
            Env steps so far (sets the noise).
        rng : numpy.random.Generator
            The run's generator.
        """
        half = (self.high - self.low) / 2
        a = self.act(obs) + self.noise_scale(step) * half * rng.standard_normal(self.action_dim)
        return np.clip(a, self.low, self.high)

    def value(self, states: torch.Tensor) -> torch.Tensor:
        """Batched state value ``V(s) = Q(s, pi(s))``, ``(B, n) -> (B,)`` (a planner's terminal value).

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic(states, self.actor(states))

    # -- the pieces of the update --------------------------------------------------------------------------
    def imagined_policy(self, states: torch.Tensor) -> torch.Tensor:
        """Imagined actions: the online actor plus clipped smoothing noise (from the agent's ``generator``),
        within the bounds.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        cfg = self.config
        a = self.actor(states)
        if cfg.imagined_noise > 0:
            half = self.actor.half_range
            eps = torch.randn(a.shape, generator=self.generator) * (cfg.imagined_noise * half)
            c = cfg.imagined_noise_clip * half
            a = torch.max(torch.min(a + torch.max(torch.min(eps, c), -c), self._high_t), self._low_t)
        return a

    def bootstrap(self, states: torch.Tensor) -> torch.Tensor:
        """Target-network value ``Q^-(s, pi^-(s))``, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic_target(states, self.actor_target(states))

    def q_values(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``Q(s, a)``, ``(B, n), (B, m) -> (B,)``.

        Parameters
        ----------
        states, actions : torch.Tensor
            ``(B, n)`` states and ``(B, m)`` actions.
        """
        return self.critic(states, actions)

    def actor_step(self, b: dict[str, torch.Tensor]) -> float:
        """One actor update (equ23): minimise ``-Q(s, pi(s))`` over the real states of ``b``.

        Parameters
        ----------
        b : dict of torch.Tensor
            The update's real minibatch.
        """
        self.critic.requires_grad_(False)  # the actor's gradient needs no critic weight gradients
        with self.autocast():
            q = self.critic(b["obs"], self.actor(b["obs"]))
        actor_loss = -q.mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        self.critic.requires_grad_(True)
        return actor_loss.item()
