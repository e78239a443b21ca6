"""What DQN(-MPC) and DDPG(-MPC) share: the settings of the model-based target, the learned model with
its gate, and the batched imagined rollout of equ12.

The rollout starts from a real sample ``(s_k, a_k, r_k, s_{k+1}, terminated_k)``: step 0 is the real one;
the model then rolls ``N - 1`` steps with the current policy, one model call per imagined step for the
whole minibatch. ``rollout_start="real"`` continues from the real ``s_{k+1}`` (the reading SPEC section 5
takes); ``"predicted"`` restarts from the model's ``s_hat_{k+1}`` (the authors' code).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch

from learned_mpc.buffer import ReplayBuffer
from learned_mpc.models import PRECISIONS, DynamicsModel, adam, autocast
from learned_mpc.targets import multistep_targets
from learned_mpc.termination import TerminationFn
from mpc_bridge.checks import check_choice, check_positive

__all__ = ["AgentConfig", "ModelLearner", "Rollout", "Targets", "td_targets", "model_targets", "soft_update",
           "hard_update", "linear_schedule"]


@dataclass
class AgentConfig:
    """Settings every deep agent has: the RL core, the replay buffer and the model-based target."""

    gamma: float = 0.99
    """Discount factor γ in [0, 1)."""
    batch_size: int = 256
    """Minibatch size of every update (critic, actor and model)."""
    buffer_size: int = 100_000
    """Replay buffer capacity (a first-class setting: the paper claims the MPC variants need less)."""
    learning_starts: int = 1000
    """Env steps of uniformly random actions before learning starts."""
    train_freq: int = 1
    """Run updates every this many env steps."""
    gradient_steps: int = 1
    """Updates per ``train_freq`` env steps."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the value network (and of the actor for DDPG unless ``actor_hidden`` is set)."""
    horizon: int = 1
    """Model horizon N of equ12; 1 is the model-free baseline (no model is trained)."""
    use_model: bool = False
    """Train a learned model (true for the MPC variants, even at N = 1)."""
    model: str = "separate"
    """Learned model kind: ``"separate"`` (P_θ, R_τ; equ17) or ``"joint"`` (PR_ψ; equ71)."""
    model_hidden: tuple[int, ...] = (200, 200)
    """Hidden layer sizes of each model net."""
    model_lr: float = 1e-3
    """Adam learning rate of the model."""
    lam: float = 1.0
    """λ, weight of the reward error in the joint model loss (equ71)."""
    eps_m: float = 0.05
    """Gate ε_m: model rollouts are used only while the model's normalised validation error is below it."""
    gate_every: int = 250
    """Measure the validation error (and update the gate) every this many updates."""
    validation_fraction: float = 0.1
    """Fraction of buffer slots held out from model training, for the gate."""
    validation_batch: int = 1024
    """Held-out transitions per gate measurement."""
    ramp_updates: int = 3000
    """After the gate opens, the imagined terms' weight ramps linearly from 0 to 1 over this many updates
    (and the step-0 target blends from the one-step to the N-step target); 0 switches at once."""
    rollout_start: str = "real"
    """Imagined rollout continues from the real ``s_{k+1}`` (``"real"``) or the model's (``"predicted"``)."""
    target_mode: str = "multistep"
    """``"multistep"``: equ11/equ12 (γ^n weights, N-step sums). ``"as-coded"``: the authors' released code,
    a one-step TD target per imagined step, unit weights (use with ``rollout_start="predicted"``)."""
    termination: str = "auto"
    """Imagined terminations: ``"auto"`` (the env's known function, else a learned head), ``"learned"``
    (always the learned head) or ``"none"`` (never terminal)."""
    normalizer_every: int = 1000
    """Refresh the model's normalisation from the buffer every this many updates."""
    max_grad_norm: float = 0.0
    """Clip the critic's gradient norm to this (0: no clipping)."""
    torch_threads: int = 1
    """``torch.set_num_threads`` for the run."""
    precision: str = "fp32"
    """Training precision, one of :data:`learned_mpc.models.PRECISIONS`: ``"fp32"``, or ``"bf16-mixed"`` (bf16
    autocast for the forward and backward passes of the critic, actor and model updates; fp32 weights,
    optimiser state, output layers, targets, model rollouts, gate and loss reductions). Acting is fp32."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        for name in ("batch_size", "buffer_size", "train_freq", "gradient_steps", "horizon", "gate_every",
                     "validation_batch", "normalizer_every", "torch_threads"):
            check_positive(name, getattr(self, name), integer=True)
        check_positive("learning_starts", self.learning_starts, strict=False, integer=True)
        check_positive("ramp_updates", self.ramp_updates, strict=False, integer=True)
        for name in ("model_lr", "lam", "eps_m"):
            check_positive(name, getattr(self, name))
        check_positive("max_grad_norm", self.max_grad_norm, strict=False)
        check_choice("model", self.model, ("separate", "joint"))
        check_choice("rollout_start", self.rollout_start, ("real", "predicted"))
        check_choice("target_mode", self.target_mode, ("multistep", "as-coded"))
        check_choice("termination", self.termination, ("auto", "learned", "none"))
        check_choice("precision", self.precision, PRECISIONS)
        self.hidden = _sizes("hidden", self.hidden)
        self.model_hidden = _sizes("model_hidden", self.model_hidden)
        if not 0.0 <= self.validation_fraction < 0.5:
            raise ValueError(f"validation_fraction must be in [0, 0.5), got {self.validation_fraction!r}")
        if self.horizon > 1 and not self.use_model:
            raise ValueError(f"horizon {self.horizon} > 1 needs use_model=True (an MPC variant)")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def _sizes(name: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, int):
        value = (value,)
    try:
        sizes = tuple(int(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of positive layer sizes, got {value!r}") from exc
    if any(s <= 0 for s in sizes) or any(float(v) != int(v) for v in value):
        raise ValueError(f"{name} must be a sequence of positive layer sizes, got {value!r}")
    return sizes


class Targets(NamedTuple):
    """What the critic regresses: ``Q(states[:, n], actions[:, n])`` on ``y[:, n]`` where ``valid``."""

    states: torch.Tensor
    """``(B, N, n)`` states."""
    actions: torch.Tensor
    """``(B, N)`` integer actions (DQN) or ``(B, N, m)`` (DDPG)."""
    y: torch.Tensor
    """``(B, N)`` targets."""
    valid: torch.Tensor
    """``(B, N)`` bool mask."""
    gamma: float
    """Discount of the per-step weights ``gamma^n`` (1.0 for the as-coded unit weights)."""
    weights: torch.Tensor | None
    """``(N,)`` extra factors (the ramp of the imagined terms), or ``None``."""

def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """Polyak update ``target <- (1 - tau) target + tau source`` (in place, one fused op per list).

    Parameters
    ----------
    target, source : torch.nn.Module
        Networks of the same architecture.
    tau : float
        Step size in (0, 1].
    """
    with torch.no_grad():
        t, s = list(target.parameters()), list(source.parameters())
        torch._foreach_mul_(t, 1.0 - tau)
        torch._foreach_add_(t, s, alpha=tau)


def hard_update(target: torch.nn.Module, source: torch.nn.Module) -> None:
    """Copy ``source``'s parameters into ``target``.

    Parameters
    ----------
    target, source : torch.nn.Module
        Networks of the same architecture.
    """
    target.load_state_dict(source.state_dict())


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """Linear interpolation from ``start`` to ``end`` over ``duration`` steps, then ``end``.

    Parameters
    ----------
    start, end : float
        Values at ``t = 0`` and ``t >= duration``.
    duration : int
        Length of the ramp (0: ``end`` at once).
    t : int
        Current step.
    """
    if duration <= 0 or t >= duration:
        return end
    return start + (end - start) * t / duration


@dataclass
class Rollout:
    """A batched imagined rollout of ``N`` steps (step 0 real).

    ``states[:, n]`` is ``s_{k+n}`` for ``n = 0..N`` (``states[:, 1]`` is the real ``s_{k+1}`` or, with
    ``rollout_start="predicted"``, the model's), ``actions[:, n]`` is ``a_{k+n}``, ``rewards[:, n]`` is
    ``r_{k+n}`` (``rewards[:, 0]`` real) and ``terminated[:, n]`` is true when ``s_{k+n+1}`` is terminal
    (``terminated[:, 0]`` real).
    """

    states: torch.Tensor
    """``(B, N + 1, n)`` states."""
    actions: torch.Tensor
    """``(B, N, m)`` continuous actions or ``(B, N)`` integer actions."""
    rewards: torch.Tensor
    """``(B, N)`` rewards."""
    terminated: torch.Tensor
    """``(B, N)`` bool terminations."""


class ModelLearner:
    """The learned model, its optimiser, the ε_m gate with its ramp, and the imagined rollout.

    Parameters
    ----------
    config : AgentConfig
        The agent's settings (model kind, sizes, gate, ramp, rollout start, termination).
    obs_dim : int
        State size.
    action_dim : int
        Action size, or number of actions when ``discrete``.
    discrete : bool
        Integer actions.
    termination_fn : callable or None
        The env's known termination function; ``None`` (or ``config.termination="learned"``) trains a
        termination head instead.
    generator : torch.Generator, optional
        Draws the model's initial weights (the agents pass their own); ``None``: the process-wide torch RNG.
    """

    def __init__(
        self, config: AgentConfig, obs_dim: int, action_dim: int, discrete: bool, termination_fn: TerminationFn | None,
        *, generator: torch.Generator | None = None,
    ) -> None:
        self.config = config
        self.discrete = discrete
        if config.termination == "none":
            from learned_mpc.termination import never

            termination_fn, learned = never, False
        else:
            learned = config.termination == "learned" or termination_fn is None
        self.termination_fn = None if learned else termination_fn
        self.model = DynamicsModel(obs_dim, action_dim, discrete, config.model, config.model_hidden, config.lam,
                                   learn_termination=learned, generator=generator)
        self.optimizer = adam(self.model.parameters(), config.model_lr)
        self.updates = 0
        self.gate_open = False
        self.opened_at = 0
        self.val_error = float("nan")
        self.last_loss = float("nan")

    # -- training and the gate -----------------------------------------------------------------------------
    def train_step(self, buffer: ReplayBuffer) -> float:
        """One model update on a minibatch of the training split; refreshes normalisation and the gate.

        Parameters
        ----------
        buffer : ReplayBuffer
            The replay buffer.

        Returns
        -------
        float
            The minibatch loss.
        """
        cfg = self.config
        if self.updates % cfg.normalizer_every == 0:
            self.model.set_normalization(buffer.statistics())
        batch = buffer.sample(cfg.batch_size, split="train")
        with autocast(cfg.precision):  # the nets' output layers are fp32, so the loss reduces in fp32
            loss = self.model.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.updates += 1
        if self.updates % cfg.gate_every == 0:
            self.update_gate(buffer)
        self.last_loss = loss.item()
        return self.last_loss

    def update_gate(self, buffer: ReplayBuffer) -> None:
        """Measure the normalised error on held-out transitions and open or close the gate.

        Parameters
        ----------
        buffer : ReplayBuffer
            The replay buffer (its validation split).
        """
        if buffer.split_sizes()[1] < 32:
            return
        self.val_error = self.model.validation_error(buffer.sample(self.config.validation_batch, "validation"))
        is_open = self.val_error < self.config.eps_m
        if is_open and not self.gate_open:
            self.opened_at = self.updates
        self.gate_open = is_open

    def weight(self) -> float:
        """Weight of the imagined terms now: 0 while the gate is closed, then a linear ramp to 1."""
        if not self.gate_open:
            return 0.0
        ramp = self.config.ramp_updates
        return 1.0 if ramp == 0 else min(1.0, (self.updates - self.opened_at) / ramp)

    # -- imagination ---------------------------------------------------------------------------------------
    def terminal(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Whether the imagined transition ``(s, a) -> s_next`` ends in a terminal state, ``(B,)`` bool.

        Parameters
        ----------
        s, a, s_next : torch.Tensor
            Batched state, action and predicted next state.
        """
        if self.termination_fn is not None:
            return self.termination_fn(s_next)
        return self.model.termination_logit(s, a) > 0

    @torch.no_grad()
    def rollout(self, batch: dict[str, torch.Tensor], policy: Callable[[torch.Tensor], torch.Tensor],
                horizon: int) -> Rollout:
        """Roll the model ``horizon - 1`` steps from a real minibatch with ``policy``.

        Parameters
        ----------
        batch : dict of torch.Tensor
            Real transitions (``obs``, ``actions``, ``rewards``, ``next_obs``, ``terminated``).
        policy : callable
            Batched policy for the imagined actions ``a_{k+n} = policy(s_{k+n})``.
        horizon : int
            N (>= 1).

        Returns
        -------
        Rollout
        """
        s0, a0 = batch["obs"], batch["actions"]
        s = batch["next_obs"]
        if self.config.rollout_start == "predicted":
            s = self.model(s0, a0)[0]
        states: list[torch.Tensor] = [s0, s]
        actions: list[torch.Tensor] = [a0]
        rewards: list[torch.Tensor] = [batch["rewards"]]
        terms: list[torch.Tensor] = [batch["terminated"]]
        for _ in range(horizon - 1):
            a = policy(s)
            s_next, r = self.model(s, a)
            terms.append(self.terminal(s, a, s_next))
            states.append(s_next)
            actions.append(a)
            rewards.append(r)
            s = s_next
        return Rollout(torch.stack(states, 1), torch.stack(actions, 1), torch.stack(rewards, 1),
                       torch.stack(terms, 1))

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Model, optimiser and gate state."""
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(), "updates": self.updates,
                "gate_open": self.gate_open, "opened_at": self.opened_at, "val_error": self.val_error,
                "last_loss": self.last_loss}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            A learner state.
        """
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        for k in ("updates", "gate_open", "opened_at", "val_error", "last_loss"):
            setattr(self, k, state[k])


def check_sizes(name: str, value: Sequence[int]) -> tuple[int, ...]:
    """Validate a sequence of layer sizes (public for the agents' configs).

    Parameters
    ----------
    name : str
        Field name for the error message.
    value : sequence of int
        Layer sizes.
    """
    return _sizes(name, value)


def td_targets(b: dict[str, torch.Tensor], bootstrap: Callable[[torch.Tensor], torch.Tensor], gamma: float) -> Targets:
    """One-step TD targets (equ2): ``r + gamma (1 - terminated) V^-(s')``, as a horizon-1 :class:`Targets`.

    Parameters
    ----------
    b : dict of torch.Tensor
        A real minibatch.
    bootstrap : callable
        Target-network value ``V^-(s)`` on batched states, ``(B, n) -> (B,)``.
    gamma : float
        Discount factor.
    """
    y, valid = multistep_targets(b["rewards"][:, None], bootstrap(b["next_obs"]), gamma, b["terminated"][:, None])
    return Targets(b["obs"][:, None], b["actions"][:, None], y, valid, gamma, None)


def model_targets(
    b: dict[str, torch.Tensor],
    learner: ModelLearner,
    policy: Callable[[torch.Tensor], torch.Tensor],
    bootstrap: Callable[[torch.Tensor], torch.Tensor],
    config: AgentConfig,
) -> Targets:
    """N-step model targets (equ12) while the gate is open; the one-step TD target otherwise.

    Shared by DQN-MPC and DDPG-MPC, which differ only in ``policy`` (the imagined actions) and ``bootstrap``
    (``max_a Q^-(s, a)`` or ``Q^-(s, pi^-(s))``). During the ramp after the gate opens, step 0 is blended
    from the TD target and the imagined terms are weighted by the ramp.

    Parameters
    ----------
    b : dict of torch.Tensor
        A real minibatch.
    learner : ModelLearner
        The model, its gate and ramp, and the batched rollout.
    policy : callable
        Imagined policy on batched states.
    bootstrap : callable
        Target-network value on batched states, ``(B, n) -> (B,)``.
    config : AgentConfig
        ``horizon``, ``gamma`` and ``target_mode``.
    """
    N, gamma = config.horizon, config.gamma
    w = learner.weight()
    if w == 0.0 or N == 1:
        return td_targets(b, bootstrap, gamma)
    ro = learner.rollout(b, policy, N)
    B = ro.rewards.shape[0]
    y1 = None
    if config.target_mode == "multistep":
        if w < 1.0:  # one target-network call for the bootstrap and the ramp's one-step target
            v, v1 = bootstrap(torch.cat([ro.states[:, N], b["next_obs"]])).split(B)
            y1 = multistep_targets(b["rewards"][:, None], v1, gamma, b["terminated"][:, None])[0][:, 0]
        else:
            v = bootstrap(ro.states[:, N])
        y, valid = multistep_targets(ro.rewards, v, gamma, ro.terminated)
        loss_gamma = gamma
    else:  # as-coded: a one-step TD target per step, unit weights; step 0 bootstraps on the real s_{k+1}
        nxt = torch.cat([b["next_obs"][:, None], ro.states[:, 2:]], 1)
        v = bootstrap(nxt.flatten(0, 1)).view(B, N)
        y = ro.rewards + gamma * (~ro.terminated) * v
        valid = multistep_targets(ro.rewards, v[:, -1], gamma, ro.terminated)[1]
        loss_gamma = 1.0
        y1 = y[:, 0].clone()  # step 0 of the as-coded target is already the one-step TD target
    weights = None
    if w < 1.0:  # ramp in after the gate opens: blend step 0 from the TD target, scale imagined terms
        y[:, 0] = (1.0 - w) * y1 + w * y[:, 0]
        weights = torch.full((N,), w)
        weights[0] = 1.0
    return Targets(ro.states[:, :N], ro.actions, y, valid, loss_gamma, weights)
