"""DDPG and DDPG-MPC: one agent, the target computation the only difference.

DDPG regresses ``Q(s_k, a_k)`` on ``r_k + gamma Q^-(s_{k+1}, pi^-(s_{k+1}))`` and trains the actor on
``-Q(s, pi(s))`` over real states (equ23). DDPG-MPC (``use_model=True``, ``horizon=N``) also trains a learned
model at every update and, while its held-out error is below ``eps_m``, regresses
``Q(s_{k+n}, a_{k+n})``, ``n = 0..N-1``, on the N-step targets of equ12 along a batched model rollout, with
``gamma^n`` weights (equ11); the bootstrap is ``Q^-(s_{k+N}, pi^-(s_{k+N}))``. The imagined actions are the
online actor's with clipped Gaussian smoothing noise (``imagined_noise``), clipped to the bounds, so the
regression does not chase a saturated actor. See :meth:`DDPGAgent.td_targets` and
:meth:`DDPGAgent.model_targets`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from learned_mpc.agents.common import (
    AgentConfig,
    ModelLearner,
    Targets,
    check_sizes,
    linear_schedule,
    model_targets,
    soft_update,
    td_targets,
)
from learned_mpc.buffer import ReplayBuffer
from learned_mpc.models import adam, mlp
from learned_mpc.targets import multistep_loss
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
    """

    def __init__(self, obs_dim: int, low: np.ndarray, high: np.ndarray, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, len(low))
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
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = mlp(obs_dim + action_dim, hidden, 1)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``Q(s, a)`` as ``(B,)``.

        Parameters
        ----------
        s, a : torch.Tensor
            ``(B, n)`` states and ``(B, m)`` actions.
        """
        return self.net(torch.cat([s, a], dim=-1))[:, 0]


class DDPGAgent:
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
        Seeds the network initialisation and the smoothing-noise generator.
    """

    discrete = False

    def __init__(self, obs_dim: int, low: Any, high: Any, config: DDPGConfig,
                 termination_fn: TerminationFn | None = None, seed: int = 0) -> None:
        if not isinstance(config, DDPGConfig):
            raise ValueError(f"config must be a DDPGConfig, got {type(config).__name__}")
        low, high = np.asarray(low, dtype=np.float64).ravel(), np.asarray(high, dtype=np.float64).ravel()
        if low.shape != high.shape or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))) \
                or np.any(low >= high):
            raise ValueError("low and high must be finite action bounds of one shape with low < high")
        self.config = config
        self.obs_dim, self.action_dim = int(obs_dim), len(low)
        self.low, self.high = low, high
        torch.manual_seed(seed)
        self.actor = Actor(self.obs_dim, low, high, config.actor_hidden or config.hidden)
        self.critic = Critic(self.obs_dim, self.action_dim, config.hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = adam(self.actor.parameters(), config.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), config.critic_lr)
        self.learner = (ModelLearner(config, self.obs_dim, self.action_dim, False, termination_fn)
                        if config.use_model else None)
        self.model = self.learner.model if self.learner else None
        self.generator = torch.Generator().manual_seed(int(seed))
        self._low_t = torch.as_tensor(low, dtype=torch.float32)
        self._high_t = torch.as_tensor(high, dtype=torch.float32)
        self.updates = 0
        # The one place DDPG-MPC differs from DDPG:
        self.targets = self.model_targets if config.use_model else self.td_targets

    # -- acting --------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Controller protocol: the greedy policy has no episode state, so nothing to forget.

        Parameters
        ----------
        seed : int, optional
            Unused (the greedy policy is deterministic).
        """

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

    def imagined_policy(self, states: torch.Tensor) -> torch.Tensor:
        """Imagined actions: the online actor plus clipped smoothing noise, within the bounds.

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

    # -- targets -------------------------------------------------------------------------------------------
    def bootstrap(self, states: torch.Tensor) -> torch.Tensor:
        """Target-network value ``Q^-(s, pi^-(s))`` of batched states, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.critic_target(states, self.actor_target(states))

    @torch.no_grad()
    def td_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """One-step TD targets: ``r + gamma (1 - terminated) Q^-(s', pi^-(s'))``.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return td_targets(b, self.bootstrap, self.config.gamma)

    @torch.no_grad()
    def model_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """N-step model targets (equ12) with the smoothed imagined policy while the gate is open; TD otherwise.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return model_targets(b, self.learner, self.imagined_policy, self.bootstrap, self.config)

    # -- learning ------------------------------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One update: the model (if any), the critic (equ11), the actor (equ23), the target networks.

        Parameters
        ----------
        buffer : ReplayBuffer
            The replay buffer.

        Returns
        -------
        dict
            ``q_loss``, ``actor_loss`` and, with a model, ``model_loss``.
        """
        cfg = self.config
        out = {}
        if self.learner is not None:
            out["model_loss"] = self.learner.train_step(buffer)
        b = buffer.sample(cfg.batch_size)
        t = self.targets(b)
        B, N = t.y.shape
        q = self.critic(t.states.flatten(0, 1), t.actions.flatten(0, 1)).view(B, N)
        critic_loss = multistep_loss(q, t.y, t.valid, t.gamma, t.weights)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
        self.critic_optimizer.step()

        self.critic.requires_grad_(False)  # the actor's gradient needs no critic weight gradients
        actor_loss = -self.critic(b["obs"], self.actor(b["obs"])).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        self.critic.requires_grad_(True)

        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        self.updates += 1
        out["q_loss"] = critic_loss.item()
        out["actor_loss"] = actor_loss.item()
        return out

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers, model, counters and the smoothing-noise generator."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(), "updates": self.updates,
                "generator": self.generator.get_state(),
                "learner": self.learner.state_dict() if self.learner else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            An agent state.
        """
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_optimizer", "critic_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = state["updates"]
        self.generator.set_state(state["generator"])
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
