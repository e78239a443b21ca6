"""The value-agent skeleton of DQN(-MPC) and DDPG(-MPC): one base class for the family, one training step.

Read top to bottom (as in CleanRL), in the order things happen:

1. **Construction.** Two ``torch.Generator`` objects come from ``seed``: one draws the initial weights (of
   the networks, then of the learned model), the other every random number of the updates (DDPG-MPC's
   smoothing noise on imagined actions). No agent reads or changes the process-wide torch RNG. The subclass
   builds its networks (:meth:`ValueAgent.build`); the base makes frozen target copies, the optimisers, the
   learned model when the config asks for one, and **the one switch between a baseline and its MPC
   variant**: ``targets`` is :meth:`ValueAgent.td_targets` (equ2) or :meth:`ValueAgent.model_targets`
   (equ12, the same function for DQN-MPC and DDPG-MPC).
2. **What a subclass fills in.** ``build`` (networks and learning rates), ``q_values`` (the critic on the
   target's state-action pairs), ``bootstrap`` (the target network's value of a state), ``imagined_policy``
   (the actions of the model rollout), ``actor_step`` (DDPG only), and acting: ``act``, ``explore``,
   ``value``.
3. **One update** (:meth:`ValueAgent.update`): sample a minibatch -> one model step and the gate -> targets
   (TD or model) -> the critic loss of equ11 -> the actor step, if any -> the target networks (Polyak with
   ``tau < 1``, else a hard copy every ``target_update_interval`` updates). With ``precision="bf16-mixed"``
   the model, critic and actor passes run under :meth:`ValueAgent.autocast`; targets stay fp32.
4. **Checkpoints.** :meth:`ValueAgent.state_dict` holds the networks, target networks, optimisers, the
   update counter, the sampling generator and the model learner, so a restored agent continues bit for bit.
"""

from __future__ import annotations

import abc
import contextlib
import copy
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch
from torch import nn

from learned_mpc.agents.common import (
    AgentConfig,
    ModelLearner,
    Targets,
    hard_update,
    model_targets,
    soft_update,
    td_targets,
)
from learned_mpc.buffer import ReplayBuffer
from learned_mpc.models import adam, autocast
from learned_mpc.targets import multistep_loss
from learned_mpc.termination import TerminationFn
from mpc_bridge.checks import check_positive

__all__ = ["ValueAgent", "Networks", "frozen_copy", "sampling_seed"]

# Checkpoints of DQNAgent written before this base existed named its critic "q".
_LEGACY_DQN_KEYS = {"q": "critic", "q_target": "critic_target", "optimizer": "critic_optimizer"}


class Networks(NamedTuple):
    """What :meth:`ValueAgent.build` returns: the online networks and their Adam learning rates."""

    critic: nn.Module
    """The action-value network (DQN: ``s -> Q(s, .)``; DDPG: ``(s, a) -> Q(s, a)``)."""
    critic_lr: float
    """Learning rate of the critic."""
    actor: nn.Module | None = None
    """The deterministic policy, or ``None`` (DQN)."""
    actor_lr: float = 0.0
    """Learning rate of the actor (unused without one)."""


def frozen_copy(net: nn.Module) -> nn.Module:
    """A deep copy of ``net`` with gradients off: a target network.

    Parameters
    ----------
    net : torch.nn.Module
        The online network.
    """
    return copy.deepcopy(net).requires_grad_(False)


def sampling_seed(seed: int) -> int:
    """Seed of an agent's sampling generator: a 64-bit stream of its own, apart from the weight draws.

    Parameters
    ----------
    seed : int
        The agent's seed (>= 0).
    """
    return int(np.random.SeedSequence([int(seed), 1]).generate_state(1, dtype=np.uint64)[0])


class ValueAgent(abc.ABC):
    """An off-policy value agent with an optional learned model and the multi-step target (equ11, equ12).

    Parameters
    ----------
    obs_dim : int
        Observation size.
    action_dim : int
        Action size (continuous), or number of actions (discrete).
    config : AgentConfig
        Settings, an instance of the subclass's ``config_class`` (which adds ``tau`` and the learning rates).
    termination_fn : callable or None
        The env's known termination function for imagined steps; ``None`` learns a termination head.
    seed : int
        Seeds the agent's own generators: the initial weights (networks first, then the model; the same
        networks as ``torch.manual_seed(seed)`` followed by default torch initialisation) and, through
        :func:`sampling_seed`, the random numbers of the updates.
    """

    config_class: ClassVar[type[AgentConfig]] = AgentConfig
    """The config type the agent accepts."""
    discrete: ClassVar[bool]
    """Integer actions (DQN) or a box (DDPG)."""
    target_update_interval: int = 1
    """With ``tau = 1``: copy the online networks into the target networks every this many updates."""

    def __init__(self, obs_dim: int, action_dim: int, config: AgentConfig, termination_fn: TerminationFn | None,
                 seed: int) -> None:
        if not isinstance(config, self.config_class):
            raise ValueError(f"config must be a {self.config_class.__name__}, got {type(config).__name__}")
        check_positive("obs_dim", obs_dim, integer=True)
        check_positive("seed", seed, strict=False, integer=True)
        self.config = config
        self.obs_dim, self.action_dim, self.seed = int(obs_dim), int(action_dim), int(seed)
        init = torch.Generator().manual_seed(self.seed)
        self.generator = torch.Generator().manual_seed(sampling_seed(self.seed))
        nets = self.build(init)
        self.critic, self.actor = nets.critic, nets.actor
        self.critic_target = frozen_copy(self.critic)
        self.actor_target = None if self.actor is None else frozen_copy(self.actor)
        self.critic_optimizer = adam(self.critic.parameters(), nets.critic_lr)
        self.actor_optimizer = None if self.actor is None else adam(self.actor.parameters(), nets.actor_lr)
        self.learner = (ModelLearner(config, self.obs_dim, self.action_dim, self.discrete, termination_fn,
                                     generator=init) if config.use_model else None)
        self.model = self.learner.model if self.learner else None
        self.updates = 0
        # The one place an MPC variant differs from its baseline:
        self.targets = self.model_targets if config.use_model else self.td_targets

    # -- what a subclass fills in --------------------------------------------------------------------------
    @abc.abstractmethod
    def build(self, generator: torch.Generator) -> Networks:
        """The online networks, their weights drawn from ``generator``.

        Parameters
        ----------
        generator : torch.Generator
            The agent's initialisation generator.
        """

    @abc.abstractmethod
    def q_values(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Online ``Q(s, a)`` of flat batches, ``(B, n), (B,) or (B, m) -> (B,)`` (carries the gradient).

        Parameters
        ----------
        states, actions : torch.Tensor
            States and the actions taken in them.
        """

    @abc.abstractmethod
    def bootstrap(self, states: torch.Tensor) -> torch.Tensor:
        """Target-network value ``V^-(s)`` of batched states, ``(B, n) -> (B,)``.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """

    @abc.abstractmethod
    def imagined_policy(self, states: torch.Tensor) -> torch.Tensor:
        """Batched actions ``a_{k+n} = pi(s_{k+n})`` of the imagined rollout.

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """

    def actor_step(self, b: dict[str, torch.Tensor]) -> float | None:
        """One actor update on the real minibatch ``b``; returns its loss, or ``None`` without an actor.

        Parameters
        ----------
        b : dict of torch.Tensor
            The update's real minibatch.
        """
        return None

    @abc.abstractmethod
    def act(self, obs: np.ndarray) -> Any:
        """The deterministic (greedy) action of one observation.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        """

    @abc.abstractmethod
    def explore(self, obs: np.ndarray, step: int, rng: np.random.Generator) -> Any:
        """The exploring action of one observation at env step ``step``, drawn from the run's ``rng``.

        Parameters
        ----------
        obs : numpy.ndarray
            One observation.
        step : int
            Env steps so far (sets the exploration schedule).
        rng : numpy.random.Generator
            The run's generator.
        """

    @abc.abstractmethod
    def value(self, states: torch.Tensor) -> torch.Tensor:
        """Batched online state value ``V(s)``, ``(B, n) -> (B,)`` (a planner's terminal value).

        Parameters
        ----------
        states : torch.Tensor
            ``(B, n)`` states.
        """

    def reset(self, seed: int | None = None) -> None:
        """Controller protocol: the greedy policy has no episode state, so nothing to forget.

        Parameters
        ----------
        seed : int, optional
            Unused (the greedy policy is deterministic).
        """
        return None

    def autocast(self) -> contextlib.AbstractContextManager:
        """The context of the update's forward passes: bf16 autocast under ``precision="bf16-mixed"``, else
        nothing (see :func:`learned_mpc.models.autocast`). Enter it once per pass: leaving it drops the
        bf16 copies of the weights, so a pass after an optimiser step sees the new weights."""
        return autocast(self.config.precision)

    # -- targets -------------------------------------------------------------------------------------------
    @torch.no_grad()
    def td_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """One-step TD targets (equ2): ``r + gamma (1 - terminated) V^-(s')``; the baselines' target.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return td_targets(b, self.bootstrap, self.config.gamma)

    @torch.no_grad()
    def model_targets(self, b: dict[str, torch.Tensor]) -> Targets:
        """N-step model targets (equ12) along :meth:`imagined_policy` while the gate is open; TD otherwise.

        Parameters
        ----------
        b : dict of torch.Tensor
            A real minibatch.
        """
        return model_targets(b, self.learner, self.imagined_policy, self.bootstrap, self.config)

    # -- learning ------------------------------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One update: the model (if any), the critic (equ11), the actor (if any), the target networks.

        Parameters
        ----------
        buffer : ReplayBuffer
            The replay buffer (of this agent's observation and action sizes).

        Returns
        -------
        dict
            ``q_loss``, with an actor ``actor_loss``, with a model ``model_loss``.
        """
        self._check_buffer(buffer)
        cfg = self.config
        out = {}
        if self.learner is not None:
            out["model_loss"] = self.learner.train_step(buffer)
        b = buffer.sample(cfg.batch_size)
        t = self.targets(b)
        B, N = t.y.shape
        with self.autocast():  # one forward for the B x N stacked rows; fp32 out of the output layer
            q = self.q_values(t.states.flatten(0, 1), t.actions.flatten(0, 1)).view(B, N)
        critic_loss = multistep_loss(q, t.y, t.valid, t.gamma, t.weights)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
        self.critic_optimizer.step()
        out["q_loss"] = critic_loss.item()
        actor_loss = self.actor_step(b)
        if actor_loss is not None:
            out["actor_loss"] = actor_loss
        self.updates += 1
        self.update_target_networks()
        return out

    def update_target_networks(self) -> None:
        """Polyak step ``tau`` of every target network, or with ``tau = 1`` a copy every
        ``target_update_interval`` updates."""
        pairs = [(self.critic_target, self.critic)]
        if self.actor is not None:
            pairs.append((self.actor_target, self.actor))
        tau = self.config.tau
        if tau < 1.0:
            for target, source in pairs:
                soft_update(target, source, tau)
        elif self.updates % self.target_update_interval == 0:
            for target, source in pairs:
                hard_update(target, source)

    def _check_buffer(self, buffer: ReplayBuffer) -> None:
        if not isinstance(buffer, ReplayBuffer):
            raise ValueError(f"buffer must be a ReplayBuffer, got {type(buffer).__name__}")
        want = (self.obs_dim, self.discrete, 1 if self.discrete else self.action_dim)
        got = (buffer.obs_dim, buffer.discrete, buffer.action_dim)
        if got != want:
            raise ValueError(f"buffer holds (obs_dim, discrete, action_dim) = {got}, the agent needs {want}; "
                             "build the buffer from the agent's env")

    # -- checkpoints ---------------------------------------------------------------------------------------
    def _parts(self) -> tuple[str, ...]:
        parts = ("critic", "critic_target", "critic_optimizer")
        return parts + (("actor", "actor_target", "actor_optimizer") if self.actor is not None else ())

    def state_dict(self) -> dict[str, Any]:
        """Networks, target networks, optimisers, the update counter, the sampling generator and the model
        learner (``None`` for a baseline)."""
        state: dict[str, Any] = {name: getattr(self, name).state_dict() for name in self._parts()}
        state.update(updates=self.updates, generator=self.generator.get_state(),
                     learner=self.learner.state_dict() if self.learner else None)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict` of an agent of the same class and config.

        Also reads the states :class:`~learned_mpc.agents.dqn.DQNAgent` wrote before this base class (its
        networks under ``q``, ``q_target``, ``optimizer``, no generator: it drew no random numbers).

        Parameters
        ----------
        state : dict
            An agent state.
        """
        if not isinstance(state, dict):
            raise ValueError(f"state must be a dict from {type(self).__name__}.state_dict(), "
                             f"got {type(state).__name__}")
        legacy = self.discrete and "q" in state
        if legacy:
            state = {_LEGACY_DQN_KEYS.get(k, k): v for k, v in state.items()}
        expected = {*self._parts(), "updates", "generator", "learner"}
        missing = sorted(expected - set(state) - ({"generator"} if legacy else set()))
        extra = sorted(set(state) - expected)
        if missing or extra:
            raise ValueError(f"state is not a {type(self).__name__} state: missing {missing}, unexpected {extra}; "
                             "load a state_dict() of the same agent class")
        if (state["learner"] is None) != (self.learner is None):
            has = "a learned model" if self.learner is not None else "no learned model"
            raise ValueError(f"state and agent disagree on the learned model: this agent has {has}; "
                             "build the agent with the config the state was saved with")
        for name in self._parts():
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
        if "generator" in state:
            self.generator.set_state(state["generator"])
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
