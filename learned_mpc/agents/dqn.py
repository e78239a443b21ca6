"""DQN and DQN-MPC: one agent, the target computation the only difference.

DQN regresses ``Q(s_k, a_k)`` on the one-step TD target ``r_k + gamma max_a Q^-(s_{k+1}, a)`` (equ2).
DQN-MPC (``use_model=True``, ``horizon=N``) also trains a learned model on every update and, while the
model's held-out error is below ``eps_m``, regresses ``Q(s_{k+n}, a_{k+n})`` for ``n = 0..N-1`` on the
N-step targets of equ12 along a batched model rollout with the greedy online policy
(``a_{k+n} = argmax_a Q(s_{k+n}, a)``), weighted by ``gamma^n`` (equ11); the bootstrap is
``max_a Q^-(s_{k+N}, a)``. See :meth:`DQNAgent.td_targets` and :meth:`DQNAgent.model_targets`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from learned_mpc.agents.common import (
    AgentConfig,
    ModelLearner,
    Targets,
    hard_update,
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


class DQNAgent:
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
        Seeds the network initialisation.
    """

    discrete = True

    def __init__(self, obs_dim: int, n_actions: int, config: DQNConfig,
                 termination_fn: TerminationFn | None = None, seed: int = 0) -> None:
        if not isinstance(config, DQNConfig):
            raise ValueError(f"config must be a DQNConfig, got {type(config).__name__}")
        self.config = config
        self.obs_dim, self.n_actions = int(obs_dim), int(n_actions)
        torch.manual_seed(seed)
        self.q = mlp(self.obs_dim, config.hidden, self.n_actions)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = adam(self.q.parameters(), config.lr)
        self.learner = (ModelLearner(config, self.obs_dim, self.n_actions, True, termination_fn)
                        if config.use_model else None)
        self.model = self.learner.model if self.learner else None
        self.critic, self.actor = self.q, None
        self.updates = 0
        # The one place DQN-MPC differs from DQN:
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
    def act(self, obs: np.ndarray) -> int:
        """Greedy action ``argmax_a Q(obs, a)``.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        """
        return int(self.q(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax(1))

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
        return self.q(states).max(1).values

    def greedy(self, states: torch.Tensor) -> torch.Tensor:
        """Batched greedy policy of the online network (the imagined actions).

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.q(states).argmax(1)

    # -- targets -------------------------------------------------------------------------------------------
    def bootstrap(self, states: torch.Tensor) -> torch.Tensor:
        """Target-network value ``max_a Q^-(s, a)`` of batched states, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """
        return self.q_target(states).max(1).values

    @torch.no_grad()
    def td_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """One-step TD targets (equ2): ``r + gamma (1 - terminated) max_a Q^-(s', a)``.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return td_targets(b, self.bootstrap, self.config.gamma)

    @torch.no_grad()
    def model_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """N-step model targets (equ12) with greedy imagined actions while the gate is open; TD otherwise.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return model_targets(b, self.learner, self.greedy, self.bootstrap, self.config)

    # -- learning ------------------------------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One update: the model (if any) on its training split, then the Q network on a minibatch.

        Parameters
        ----------
        buffer : ReplayBuffer
            The replay buffer.

        Returns
        -------
        dict
            ``q_loss`` and, with a model, ``model_loss``.
        """
        cfg = self.config
        out = {}
        if self.learner is not None:
            out["model_loss"] = self.learner.train_step(buffer)
        b = buffer.sample(cfg.batch_size)
        t = self.targets(b)
        B, N = t.y.shape
        q = self.q(t.states.flatten(0, 1)).gather(1, t.actions.reshape(-1, 1)).view(B, N)
        loss = multistep_loss(q, t.y, t.valid, t.gamma, t.weights)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        if cfg.tau < 1.0:
            soft_update(self.q_target, self.q, cfg.tau)
        elif self.updates % cfg.target_update_interval == 0:
            hard_update(self.q_target, self.q)
        out["q_loss"] = loss.item()
        return out

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers, model and counters."""
        return {"q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "updates": self.updates,
                "learner": self.learner.state_dict() if self.learner else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            An agent state.
        """
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
