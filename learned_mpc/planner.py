"""equ8 as a controller: a decision-time planner over a learned (or given) model.

:class:`LearnedMPC` chooses, at every control step, the action sequence ``a_{0:N}`` that maximises

``J(a) = sum_{k=0}^{N-1} gamma^k R(s_k, a_k) + gamma^N V(s_N)``,  ``s_{k+1} = f(s_k, a_k)``, ``s_0 = obs``,

the objective of the paper's equ8 with the exponents taken relative to the decision time (SPEC section 5).
``f``, ``R`` and ``V`` are batched torch callables: a learned model and critic from :mod:`learned_mpc`, or
exact functions (e.g. the linear-quadratic problem of :mod:`mpc_bridge`, where the planner must reproduce
equ6). The terminal value is either a state value ``V(s)`` or, with ``terminal_policy=pi``, a critic
``Q(s, a)`` evaluated at ``Q(s_N, pi(s_N))``.

Continuous actions (``gymnasium.spaces.Box``). A batched sampling method, the cross-entropy method (``"cem"``)
or model-predictive path integral control (``"mppi"``): every iteration draws ``samples`` action sequences
around a diagonal Gaussian, rolls them all through the model with one call per horizon step, and refits it
(CEM: mean and std to the ``elites`` best of the new samples and the previous elites; MPPI: the mean as the
``exp(J / temperature)``-weighted average, the std fixed). It is warm-started from the previous step's plan
shifted by one step and from the plan of an actor ``proposal(s) -> a`` rolled through the model; samples are
clipped to the bounds of the Box. When the model is differentiable, the best sampled plan is then refined by
``grad_steps`` steps of a first-order optimiser (``grad_method``: Adam, or L-BFGS) on the action sequence,
projected onto the box (a model that raises or returns no gradient falls back to the sampled plan, with one
warning).

Discrete actions (``gymnasium.spaces.Discrete``). ``"enumerate"`` evaluates all ``n**N`` plans (exact);
``"cem"`` does the same when ``n**N <= enumerate_max`` and otherwise runs a categorical CEM (one categorical
distribution per time step, refitted to the elites' action frequencies). Actions reach the callables as
``(B,)`` int64 tensors of the env's action values (the convention of :class:`learned_mpc.models.DynamicsModel`),
and ``act`` returns a numpy integer.

The first action of the best plan is applied (receding horizon); the compute time of every ``act`` call is
recorded in ``last_solve_time``, ``solve_times`` (wall clock) and ``cpu_times``.

Defaults and what they cost (measured with ``.venv/bin/python benchmarks/planner_timing.py``, section
``planner_timing`` of ``benchmarks/RESULTS.md``; 2-core shared x86 machine at load average about 12, one torch
thread, CPU time of the planner's thread; ``tests/test_planner_lq.py`` checks the accuracy): CEM with 128
samples, 16 elites (kept across iterations), 4 iterations, then 15 L-BFGS iterations on the action sequence,
float32. On the LQ checks of SPEC 4 (double integrator and a 4-state two-mass system, N = 1..10, true model
and reward, terminal critic ``Q*`` at the LQR policy, first action from cold against ``LinearMPC(P="dare")``,
error ``|a - a_mpc|_inf / max(1, |a_mpc|_inf)``) the worst error over 100 states is 1.1e-3 (median 7e-5), at
a median 14.7 ms CPU per ``act`` (31.6 ms at N = 10). Sampling alone does not get within 1% on these checks at
any tried budget: the old default (CEM 256x6, 3.3 ms) is up to 51% off; CEM 128x16x30 (12.2 ms) and CEM alone
given the default's CPU time are up to 13% and 17% off (the diagonal Gaussian stalls on the ill-conditioned
long horizons); Adam instead of L-BFGS is up to 18% (15 steps) or 3.2% (50 steps, 56 ms) off. The refinement
does not pay on a Pendulum-v1 swing-up with the exact model (N = 20: return -233 with it, -237 without, within
the spread over episodes, at 10x the CPU time per step): pass ``grad_steps=0`` for such problems.
"""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mpc_bridge.checks import as_vector, check_choice, check_positive, reject_unknown

__all__ = ["LearnedMPC", "PlannerConfig", "PlanResult", "METHODS", "GRAD_METHODS", "plan_returns"]

METHODS = ("cem", "mppi", "enumerate")
"""Optimisers: ``"cem"`` (Box and Discrete), ``"mppi"`` (Box only), ``"enumerate"`` (Discrete only)."""
GRAD_METHODS = ("adam", "lbfgs")
"""First-order optimisers of the gradient refinement (continuous actions)."""
_DTYPES = {"float32": torch.float32, "float64": torch.float64}

TorchFn = Callable[..., torch.Tensor]


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the optimiser of :class:`LearnedMPC`, validated on construction (frozen: make a new one,
    e.g. with :func:`dataclasses.replace`, to change a setting)."""

    samples: int = 128
    """Action sequences drawn per iteration (>= 2); all are rolled out in one batch."""
    elites: int = 16
    """CEM: number of best sequences the distribution is refitted to (1 <= elites <= samples). Unused by MPPI
    and by enumeration."""
    iterations: int = 4
    """Refits of the sampling distribution per control step (>= 1)."""
    keep_elites: bool = True
    """CEM: the previous iteration's elites compete with the new samples for the next elite set (they are
    not re-evaluated: the objective is deterministic), so the elite set never gets worse."""
    temperature: float = 1.0
    """MPPI: temperature ``lambda`` of the weights ``exp((J - max J) / lambda)``, in reward units (> 0)."""
    noise_std: float | np.ndarray | None = None
    """Box: sampling std per action dimension at the start of every step, in action units (scalar or shape
    ``(m,)``, > 0). ``None``: a quarter of the action range ``(high - low) / 4``, which needs a bounded action
    space. Unused for Discrete."""
    min_std: float = 1e-6
    """Floor of the sampling std, as a fraction of ``noise_std`` (>= 0), so that the search never freezes."""
    momentum: float = 0.0
    """Weight of the old distribution in each refit, ``mean <- momentum mean + (1 - momentum) new`` and the same
    for the std, or for the categorical probabilities (0 <= momentum < 1)."""
    grad_steps: int = 15
    """Box: iterations of the gradient refinement after the sampling search (>= 0; 0 turns it off). On by default
    because the LQ checks need it (module docstring); it costs about 15 forward-backward passes through the
    rollout per step, and ``grad_steps=0`` is the cheaper choice on non-convex problems where it does not pay."""
    grad_method: str = "lbfgs"
    """Optimiser of the refinement: one of ``"adam"`` or ``"lbfgs"`` (torch's L-BFGS, strong-Wolfe line
    search; ``grad_steps`` is its iteration budget)."""
    grad_lr: float = 0.1
    """Adam: step size in units of the initial sampling std (> 0), decayed linearly to 0; unused by L-BFGS."""
    enumerate_max: int = 4096
    """Discrete: with ``method="cem"``, enumerate every plan when ``n**N <= enumerate_max`` (>= 0; 0 always runs
    the categorical CEM); ``method="enumerate"`` refuses larger problems."""
    dtype: str = "float32"
    """Torch dtype of the rollouts: one of ``"float32"`` (learned nets) or ``"float64"`` (exact models)."""
    device: str = "cpu"
    """Torch device of the rollouts (the callables must accept tensors there), e.g. ``"cpu"`` or ``"cuda"``."""
    threads: int | None = 1
    """Torch CPU threads while planning (set for the call, restored after); ``None`` leaves torch's setting. One
    by default: the rollouts are small batches, where more threads cost more than they give (a user's script with
    torch's default threads took 1.16 s a step against 78 ms with one, measured for issue #24)."""

    def __post_init__(self) -> None:
        if self.threads is not None:
            check_positive("threads", self.threads, integer=True)
        check_positive("samples", self.samples, integer=True)
        if self.samples < 2:
            raise ValueError(f"samples must be >= 2, got {self.samples}")
        check_positive("elites", self.elites, integer=True)
        if self.elites > self.samples:
            raise ValueError(f"elites must be <= samples ({self.samples}), got {self.elites}")
        check_positive("iterations", self.iterations, integer=True)
        if not isinstance(self.keep_elites, (bool, np.bool_)):
            raise ValueError(f"keep_elites must be True or False, got {self.keep_elites!r}")
        check_positive("temperature", self.temperature)
        if self.noise_std is not None:
            std = np.asarray(self.noise_std, dtype=float) if _numeric(self.noise_std) else None
            if std is None or std.ndim > 1 or not np.all(np.isfinite(std)) or np.any(std <= 0):
                raise ValueError(
                    "noise_std must be None, a positive number or a 1-D array of positive numbers, "
                    f"got {self.noise_std!r}"
                )
        check_positive("min_std", self.min_std, strict=False)
        check_positive("momentum", self.momentum, strict=False)
        if self.momentum >= 1:
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum!r}")
        check_positive("grad_steps", self.grad_steps, strict=False, integer=True)
        check_choice("grad_method", self.grad_method, GRAD_METHODS)
        check_positive("grad_lr", self.grad_lr)
        check_positive("enumerate_max", self.enumerate_max, strict=False, integer=True)
        check_choice("dtype", self.dtype, tuple(_DTYPES))
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(
                f"device must be a torch device string such as 'cpu' or 'cuda', got {self.device!r}"
            ) from exc


PLANNER_FIELDS = tuple(f.name for f in fields(PlannerConfig))
"""Names of the :class:`PlannerConfig` settings that :class:`LearnedMPC` accepts as keywords."""


def _numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


@dataclass
class PlanResult:
    """What one planning step produced (also kept as :attr:`LearnedMPC.last_result`)."""

    action: np.ndarray
    """First action of the best plan: shape ``(m,)`` in the Box's dtype, or a numpy integer (Discrete)."""
    plan: np.ndarray
    """The best plan found, shape ``(N, m)`` (Box) or ``(N,)`` integers (Discrete)."""
    value: float
    """Its objective ``J`` (predicted discounted reward plus discounted terminal value)."""
    solve_time: float
    """Wall-clock seconds the step took (warm start, all iterations, refinement, bookkeeping)."""
    evaluations: int
    """Action sequences rolled out in this step (the refinement's forward passes included)."""
    refined: bool = False
    """Whether the gradient refinement improved on the best sampled plan."""


def plan_returns(
    dynamics: TorchFn,
    reward: TorchFn | None,
    terminal_value: TorchFn,
    s0: torch.Tensor,
    plans: torch.Tensor,
    gamma: float = 1.0,
    *,
    terminal_policy: TorchFn | None = None,
    termination: TorchFn | None = None,
) -> torch.Tensor:
    """Objective of equ8 for a batch of action sequences, with one model call per horizon step.

    Parameters
    ----------
    dynamics : callable
        ``dynamics(s, a) -> s'`` on batches, ``(B, n), (B, m) -> (B, n)``; with ``reward=None`` a joint model
        ``dynamics(s, a) -> (s', r)`` (one call per step, e.g. a :class:`learned_mpc.models.DynamicsModel`).
    reward : callable or None
        ``reward(s, a) -> r`` on batches, ``(B, n), (B, m) -> (B,)`` (a ``(B, 1)`` result is accepted).
    terminal_value : callable
        ``terminal_value(s) -> V`` with shape ``(B,)``; with ``terminal_policy`` it is a critic called as
        ``terminal_value(s, terminal_policy(s))``.
    s0 : torch.Tensor
        Initial state, shape ``(n,)`` (shared by all sequences) or ``(B, n)``.
    plans : torch.Tensor
        Action sequences, time-major within each sequence: shape ``(B, N, m)`` (continuous), or ``(B, N)``
        integers (discrete: each step's actions reach the callables as a ``(B,)`` integer tensor).
    gamma : float, default 1.0
        Discount factor in ``[0, 1]``.
    terminal_policy : callable, optional
        ``pi(s) -> a`` on batches; the terminal value becomes ``Q(s_N, pi(s_N))``.
    termination : callable, optional
        ``termination(s') -> done`` on batches of next states (bool, ``(B,)``), the convention of
        :mod:`learned_mpc.termination`: once a step is terminal, later rewards and the terminal value are
        dropped (the reward of the terminal step itself counts).

    Returns
    -------
    torch.Tensor
        ``J`` for every sequence, shape ``(B,)``; non-finite values (a diverging model) become ``-inf``.
    """
    discrete = plans.ndim == 2 and not torch.is_floating_point(plans)
    if not discrete and plans.ndim != 3:
        raise ValueError(f"plans must have shape (B, N, m), or (B, N) integers, got {tuple(plans.shape)}")
    batch, horizon = plans.shape[:2]
    s = s0.expand(batch, -1) if s0.ndim == 1 else s0
    if s.ndim != 2 or s.shape[0] != batch:
        raise ValueError(f"s0 must have shape (n,) or ({batch}, n), got {tuple(s0.shape)}")
    total: torch.Tensor | float = 0.0
    alive = None  # (B,) bool once a termination function has been consulted
    discount = 1.0
    for k in range(horizon):
        a = plans[:, k] if discrete else plans[:, k, :]
        if reward is None:
            out = dynamics(s, a)
            if not isinstance(out, tuple) or len(out) != 2:
                raise ValueError("with reward=None, dynamics must return a pair (next_states, rewards)")
            s_next, r = out
        else:
            s_next, r = dynamics(s, a), reward(s, a)
        s_next = _batch(s_next, (batch, s.shape[1]), "dynamics")
        r = _batch(r, (batch,), "reward")
        total = total + discount * (r if alive is None else torch.where(alive, r, torch.zeros_like(r)))
        if termination is not None:
            done = _batch(termination(s_next), (batch,), "termination").to(torch.bool)
            alive = ~done if alive is None else alive & ~done
        s = s_next
        discount *= gamma
    if terminal_policy is not None:
        a_n = terminal_policy(s)
        a_n = _batch(a_n, (batch,) if discrete else (batch, plans.shape[2]), "terminal_policy")
        v = _batch(terminal_value(s, a_n), (batch,), "terminal_value")
    else:
        v = _batch(terminal_value(s), (batch,), "terminal_value")
    total = total + discount * (v if alive is None else torch.where(alive, v, torch.zeros_like(v)))
    return torch.where(torch.isfinite(total), total, torch.full_like(total, -torch.inf))


def _batch(value: Any, shape: tuple[int, ...], name: str) -> torch.Tensor:
    """Check (and, for a trailing unit axis, squeeze) the batched output of a user callable."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name} must return a torch.Tensor, got {type(value).__name__}")
    if tuple(value.shape) != shape:
        if value.numel() == int(np.prod(shape)) and value.ndim == len(shape) + 1 and value.shape[-1] == 1:
            value = value.reshape(shape)
        else:
            raise ValueError(f"{name} must return shape {shape} for this batch, got {tuple(value.shape)}")
    return value


class LearnedMPC:
    """equ8 solved at decision time: sampling-based MPC over a learned or given model.

    Parameters
    ----------
    dynamics : callable
        Prediction model ``dynamics(s, a) -> s'`` on batched torch tensors, ``(B, n), (B, m) -> (B, n)``
        (Discrete: ``a`` is a ``(B,)`` int64 tensor); with ``reward=None`` a joint model ``dynamics(s, a) ->
        (s', r)``.
    reward : callable or None
        Stage reward ``reward(s, a) -> r``, ``(B, n), (B, m) -> (B,)``; ``None`` when ``dynamics`` returns it.
    terminal_value : callable
        Terminal value ``terminal_value(s) -> V``, ``(B, n) -> (B,)``; with ``terminal_policy`` a critic
        ``Q(s, a)``, ``(B, n), (B, m) -> (B,)``, evaluated at ``Q(s_N, terminal_policy(s_N))``.
    horizon : int
        Planning horizon N (>= 1): the number of actions optimised.
    action_space : gymnasium.spaces.Box or gymnasium.spaces.Discrete
        The env's action space. Box: its shape ``(m,)`` and bounds (which may be infinite if ``noise_std`` is
        given); samples are clipped to the bounds and actions are returned in its dtype. Discrete: ``n``
        actions ``start, ..., start + n - 1``.
    gamma : float, default 1.0
        Discount factor of equ8, in ``[0, 1]``.
    method : {"cem", "mppi", "enumerate"}, default "cem"
        Optimiser: cross-entropy method (Box: Gaussian; Discrete: exact enumeration up to ``enumerate_max``
        plans, categorical beyond), MPPI (Box only; exponentially weighted average of all samples at
        ``temperature``) or exhaustive enumeration (Discrete only).
    proposal : callable, optional
        Actor ``pi(s) -> a`` on batches, ``(B, n) -> (B, m)`` (Discrete: ``(B,)`` integers): its plan, rolled
        through the model, warm-starts every step (next to the shifted previous plan).
    terminal_policy : callable, optional
        Policy for the terminal critic, ``Q(s_N, terminal_policy(s_N))`` (the DDPG bootstrap of equ12).
    termination : callable, optional
        Known termination function of the next state, ``termination(s') -> done`` (bool, ``(B,)``), as
        :func:`learned_mpc.termination.termination_for` returns; rewards and the terminal value after a
        terminal step are dropped.
    seed : int, optional
        Seed of the sampling noise; same seed, same actions. :meth:`reset` can reseed.
    config : PlannerConfig, optional
        Optimiser settings; individual fields may also be given as keywords (they override ``config``).
    **settings
        Fields of :class:`PlannerConfig`: ``samples``, ``elites``, ``iterations``, ``keep_elites``,
        ``temperature``, ``noise_std``, ``min_std``, ``momentum``, ``grad_steps``, ``grad_method``, ``grad_lr``,
        ``enumerate_max``, ``dtype``, ``device``. Others raise ``TypeError``.

    Attributes
    ----------
    last_solve_time : float or None
        Seconds the last :meth:`act` took.
    solve_times : list of float
        Wall-clock seconds of every :meth:`act` call since construction (not cleared by :meth:`reset`).
    cpu_times : list of float
        CPU seconds of the calling thread in every :meth:`act` call (robust to a loaded, shared machine).
    last_result : PlanResult or None
        The last step's action, best plan, objective and number of evaluated sequences.
    gradient_error : str or None
        Why the gradient refinement was switched off (the model raised or gave no gradient), else ``None``.

    Notes
    -----
    Implements :class:`mpc_bridge.Controller`. On a linear-quadratic problem with the true model, reward
    ``-(s'Gs + a'Ea)``, ``gamma = 1`` and terminal value ``-s'Ps`` (or the critic ``Q*`` at the LQR policy)
    with ``P`` the DARE solution, the objective is a concave quadratic whose maximiser's first action is
    equ6's (``-K s``); ``tests/test_planner_lq.py`` checks the defaults reach it.
    """

    def __init__(
        self,
        dynamics: TorchFn,
        reward: TorchFn | None,
        terminal_value: TorchFn,
        horizon: int,
        action_space: gym.spaces.Box | gym.spaces.Discrete,
        *,
        gamma: float = 1.0,
        method: str = "cem",
        proposal: TorchFn | None = None,
        terminal_policy: TorchFn | None = None,
        termination: TorchFn | None = None,
        seed: int | None = None,
        config: PlannerConfig | None = None,
        **settings: Any,
    ) -> None:
        reject_unknown("LearnedMPC", settings, PLANNER_FIELDS)
        for name, fn in (("dynamics", dynamics), ("terminal_value", terminal_value)):
            if not callable(fn):
                raise ValueError(f"{name} must be callable (batched torch tensors in and out), got {fn!r}")
        if reward is not None and not callable(reward):
            raise ValueError(f"reward must be callable or None (dynamics returns (s', r)), got {reward!r}")
        for name, fn in (("proposal", proposal), ("terminal_policy", terminal_policy), ("termination", termination)):
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be None or callable, got {fn!r}")
        check_positive("horizon", horizon, integer=True)
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if not self.discrete and (not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1):
            raise ValueError(
                "action_space must be a 1-D gymnasium.spaces.Box or a gymnasium.spaces.Discrete, "
                f"got {action_space!r}"
            )
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating)) or not 0 <= gamma <= 1:
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        check_choice("method", method, METHODS)
        if self.discrete and method == "mppi":
            raise ValueError("method 'mppi' needs a Box action space; for a Discrete one use 'cem' or 'enumerate'")
        if not self.discrete and method == "enumerate":
            raise ValueError("method 'enumerate' needs a Discrete action space; for a Box one use 'cem' or 'mppi'")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be None or a non-negative integer, got {seed!r}")
        if config is not None and not isinstance(config, PlannerConfig):
            raise ValueError(f"config must be a PlannerConfig or None, got {type(config).__name__}")
        base = {f.name: getattr(config, f.name) for f in fields(PlannerConfig)} if config is not None else {}
        self.config = PlannerConfig(**{**base, **settings})

        self.dynamics, self.reward, self.terminal_value = dynamics, reward, terminal_value
        self.proposal, self.terminal_policy, self.termination = proposal, terminal_policy, termination
        self.horizon = int(horizon)
        self.gamma = float(gamma)
        self.method = method
        self.action_space = action_space
        self._dtype = _DTYPES[self.config.dtype]
        self._device = torch.device(self.config.device)
        self.gradient_error: str | None = None

        if self.discrete:
            self._n_actions, self._start = int(action_space.n), int(action_space.start)
            self._enumerate = method == "enumerate" or (
                method == "cem" and self._n_actions**self.horizon <= self.config.enumerate_max
            )
            if method == "enumerate" and self._n_actions**self.horizon > self.config.enumerate_max:
                raise ValueError(
                    f"method 'enumerate' would evaluate n**N = {self._n_actions}**{self.horizon} plans, more than "
                    f"enumerate_max={self.config.enumerate_max}: raise enumerate_max, shorten the horizon or use 'cem'"
                )
        else:
            m = action_space.shape[0]
            low = np.asarray(action_space.low, dtype=float)
            high = np.asarray(action_space.high, dtype=float)
            if self.config.noise_std is None:
                if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                    raise ValueError("noise_std must be given when the action space has infinite bounds")
                std = (high - low) / 4.0
            else:
                std = as_vector("noise_std", self.config.noise_std, m)
            if np.any(std <= 0):
                raise ValueError("noise_std must be > 0 in every action dimension (the action range is empty?)")
            bounded = np.isfinite(low) & np.isfinite(high)
            center = np.clip(
                np.where(bounded, 0.5 * (np.where(bounded, low, 0.0) + np.where(bounded, high, 0.0)), 0.0), low, high
            )
            self._low = self._tensor(low)
            self._high = self._tensor(high)
            self._std0 = self._tensor(std)
            self._center = self._tensor(center)
        self._generator = torch.Generator(device=self._device)
        self._seed = seed
        self._generator.manual_seed(seed if seed is not None else int(np.random.SeedSequence().entropy % 2**63))
        self._plan: torch.Tensor | None = None
        self._plans_cache: torch.Tensor | None = None  # Discrete enumeration: every plan, built on first use
        self.last_solve_time: float | None = None
        self.solve_times: list[float] = []
        self.cpu_times: list[float] = []
        self.last_result: PlanResult | None = None

    # ------------------------------------------------------------------ trained agents
    @classmethod
    def from_agent(
        cls,
        agent: Any,
        horizon: int,
        action_space: gym.spaces.Box | None = None,
        *,
        gamma: float | None = None,
        warm_start: bool = True,
        **kwargs: Any,
    ) -> LearnedMPC:
        """A planner over a trained DDPG-MPC or DQN-MPC agent's learned model, reward and critic.

        The prediction model and stage reward are the agent's learned ``model(s, a) -> (s', r)`` (one call per
        horizon step). The terminal value is the bootstrap of equ12: for DDPG-MPC the critic at the actor,
        ``Q(s_N, pi(s_N))``, with the actor's plan as warm start; for DQN-MPC (Discrete actions) ``max_a Q(s_N, a)``,
        with the greedy policy ``argmax_a Q(s, a)`` as warm start. Terminations in the rollout use the agent's
        known termination function, or its learned termination head (``logit > 0``) when it has one instead.

        Parameters
        ----------
        agent : learned_mpc.agents.ddpg.DDPGAgent or learned_mpc.agents.dqn.DQNAgent
            An agent with a learned model (``use_model=True``): it needs ``model`` and ``critic`` (and ``actor``
            when continuous).
        horizon : int
            Planning horizon N.
        action_space : gymnasium.spaces.Box or gymnasium.spaces.Discrete, optional
            The env's action space; default a float32 Box on the agent's ``low`` and ``high``, or
            ``Discrete(agent.n_actions)``.
        gamma : float, optional
            Discount of equ8; default the agent's ``config.gamma``.
        warm_start : bool, default True
            Use the actor (greedy policy) as the proposal (warm start).
        **kwargs
            Further :class:`LearnedMPC` keywords (``method``, ``seed``, ``config`` and
            :class:`PlannerConfig` fields).

        Returns
        -------
        LearnedMPC
        """
        discrete = bool(getattr(agent, "discrete", False))
        for name in ("model", "critic") if discrete else ("model", "actor", "critic"):
            if getattr(agent, name, None) is None:
                raise ValueError(
                    "agent must have a learned model and a critic (and an actor when continuous): a DDPG-MPC or "
                    f"DQN-MPC agent; it has no {name}"
                )
        reject_unknown("LearnedMPC.from_agent", kwargs, ["method", "seed", "config", *PLANNER_FIELDS])
        if action_space is None:
            if discrete:
                action_space = gym.spaces.Discrete(int(agent.n_actions))
            else:
                action_space = gym.spaces.Box(np.asarray(agent.low, np.float32), np.asarray(agent.high, np.float32),
                                              dtype=np.float32)
        if gamma is None:
            gamma = float(agent.config.gamma)
        model = agent.model
        learner = getattr(agent, "learner", None)
        termination = getattr(learner, "termination_fn", None)
        dynamics: TorchFn = model
        if termination is None and getattr(model, "term_net", None) is not None:
            last: dict[str, torch.Tensor] = {}

            def dynamics(s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
                last["done"] = model.termination_logit(s, a) > 0
                return model(s, a)

            def termination(s_next: torch.Tensor) -> torch.Tensor:
                return last["done"]  # the head of the transition dynamics() just predicted

        if discrete:
            critic = agent.critic
            start = int(getattr(action_space, "start", 0))

            def max_q(s: torch.Tensor) -> torch.Tensor:
                return critic(s).max(1).values

            def greedy(s: torch.Tensor) -> torch.Tensor:
                return critic(s).argmax(1) + start

            return cls(dynamics, None, max_q, horizon, action_space, gamma=gamma,
                       proposal=greedy if warm_start else None, termination=termination, **kwargs)
        return cls(dynamics, None, agent.critic, horizon, action_space, gamma=gamma,
                   proposal=agent.actor if warm_start else None, terminal_policy=agent.actor,
                   termination=termination, **kwargs)

    @classmethod
    def from_checkpoint(cls, run_dir: Any, horizon: int, action_space: gym.spaces.Box | None = None,
                        **kwargs: Any) -> LearnedMPC:
        """A planner over the agent saved in a training run folder (``mpc-bridge train --out DIR``).

        Parameters
        ----------
        run_dir : str or pathlib.Path
            The run folder; the agent is loaded with :func:`learned_mpc.training.load_agent`.
        horizon : int
            Planning horizon N.
        action_space : gymnasium.spaces.Box, optional
            The env's action space (default from the agent's bounds).
        **kwargs
            Keywords of :meth:`from_agent`.

        Returns
        -------
        LearnedMPC
        """
        from learned_mpc.training import load_agent

        return cls.from_agent(load_agent(run_dir), horizon, action_space, **kwargs)

    # ------------------------------------------------------------------ Controller protocol
    def reset(self, seed: int | None = None) -> None:
        """Forget the shifted plan; reseed the sampling noise when ``seed`` is given.

        Parameters
        ----------
        seed : int, optional
            New seed of the sampling noise; ``None`` keeps the current random stream.
        """
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed must be None or a non-negative integer, got {seed!r}")
            self._seed = int(seed)
            self._generator.manual_seed(int(seed))
        self._plan = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Plan from ``obs`` and return the first action of the best plan.

        Parameters
        ----------
        obs : numpy.ndarray
            The current state, shape ``(n,)``, in the units the model takes.

        Returns
        -------
        numpy.ndarray or numpy.integer
            Box: the action, shape ``(m,)``, in the action space's dtype, inside its bounds. Discrete: the
            action as a numpy int64 scalar.
        """
        return self.plan(obs).action

    # ------------------------------------------------------------------ planning
    def plan(self, obs: np.ndarray) -> PlanResult:
        """Solve equ8 from ``obs`` (one receding-horizon step) and return the full result.

        Parameters
        ----------
        obs : numpy.ndarray
            The current state, shape ``(n,)``.

        Returns
        -------
        PlanResult
            First action, best plan, its objective, solve time and number of evaluated sequences.
        """
        threads, previous = self.config.threads, torch.get_num_threads()
        if threads is None or threads == previous:
            return self._planned(obs)
        torch.set_num_threads(threads)
        try:
            return self._planned(obs)
        finally:
            torch.set_num_threads(previous)

    def _planned(self, obs: np.ndarray) -> PlanResult:
        start, cpu_start = time.perf_counter(), time.thread_time()
        obs_arr = np.asarray(obs, dtype=float)
        if obs_arr.ndim != 1 or not np.all(np.isfinite(obs_arr)):
            raise ValueError(f"obs must be a finite 1-D array (one state), got shape {obs_arr.shape}")
        s0 = self._tensor(obs_arr)
        refined = False
        with torch.no_grad():
            if self.discrete:
                best_plan, best_value, evaluations = self._optimise_discrete(s0)
            else:
                best_plan, best_value, evaluations = self._optimise_box(s0)
        if not self.discrete and self.config.grad_steps > 0 and self.gradient_error is None:
            out = self._refine(s0, best_plan)
            if out is not None:
                plan, value, n_eval = out
                evaluations += n_eval
                if value > best_value:
                    best_plan, best_value, refined = plan, value, True
        self._plan = best_plan
        if self.discrete:
            action: Any = np.int64(int(best_plan[0]))
        else:
            action = best_plan[0].cpu().numpy().astype(self.action_space.dtype)
            action = np.clip(action, self.action_space.low, self.action_space.high)
        elapsed = time.perf_counter() - start
        self.last_solve_time = elapsed
        self.solve_times.append(elapsed)
        self.cpu_times.append(time.thread_time() - cpu_start)
        self.last_result = PlanResult(
            action=action,
            plan=best_plan.cpu().numpy(),
            value=float(best_value),
            solve_time=elapsed,
            evaluations=evaluations,
            refined=refined,
        )
        return self.last_result

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=float), dtype=self._dtype, device=self._device)

    def _clip(self, plans: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(plans, self._high), self._low)

    def _returns(self, s0: torch.Tensor, plans: torch.Tensor) -> torch.Tensor:
        return plan_returns(
            self.dynamics,
            self.reward,
            self.terminal_value,
            s0,
            plans,
            self.gamma,
            terminal_policy=self.terminal_policy,
            termination=self.termination,
        )

    def _actor_plan(self, s0: torch.Tensor) -> torch.Tensor | None:
        """The proposal's plan rolled through the model, ``(N, m)`` (Box) or ``(N,)`` integers (Discrete)."""
        if self.proposal is None:
            return None
        s = s0.unsqueeze(0)
        steps = []
        for _ in range(self.horizon):
            if self.discrete:
                a = _batch(self.proposal(s), (1,), "proposal").to(torch.int64)
                a = a.clamp(self._start, self._start + self._n_actions - 1)
            else:
                a = self._clip(_batch(self.proposal(s), (1, self._std0.shape[0]), "proposal").to(self._dtype))
            steps.append(a[0])
            out = self.dynamics(s, a)
            s = _batch(out[0] if self.reward is None else out, (1, s0.shape[0]), "dynamics")
        return torch.stack(steps)

    def _warm_starts(self, s0: torch.Tensor) -> list[torch.Tensor]:
        """Candidate plans: the shifted previous plan and the actor's plan rolled through the model."""
        candidates = []
        actor_plan = self._actor_plan(s0)
        if self._plan is not None:
            tail = actor_plan[-1:] if actor_plan is not None else self._plan[-1:]
            candidates.append(torch.cat([self._plan[1:], tail], dim=0))
        if actor_plan is not None:
            candidates.append(actor_plan)
        return candidates

    # ------------------------------------------------------------------ continuous actions
    def _optimise_box(self, s0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        cfg = self.config
        cands = self._warm_starts(s0) or [self._center.expand(self.horizon, self._std0.shape[0]).clone()]
        stacked = torch.stack(cands)
        cand_values = self._returns(s0, stacked)
        evaluations = stacked.shape[0]
        best_idx = int(torch.argmax(cand_values))
        best_plan, best_value = stacked[best_idx], cand_values[best_idx]
        mean = best_plan.clone()
        std = self._std0.expand_as(mean).clone()
        floor = cfg.min_std * self._std0
        n_steps, n_act = mean.shape
        elite_plans = elite_values = None
        for _ in range(cfg.iterations):
            noise = torch.randn(
                cfg.samples, n_steps, n_act, generator=self._generator, dtype=self._dtype, device=self._device
            )
            samples = self._clip(mean + std * noise)
            samples[0] = mean  # the current mean is always a candidate: the search never loses it
            values = self._returns(s0, samples)
            evaluations += cfg.samples
            top = int(torch.argmax(values))
            if values[top] > best_value:
                best_plan, best_value = samples[top].clone(), values[top]
            if not torch.isfinite(values[top]) and elite_plans is None:
                continue  # every sample diverged: keep the distribution, draw again
            if self.method == "cem":
                if cfg.keep_elites and elite_plans is not None:
                    samples = torch.cat([samples, elite_plans])
                    values = torch.cat([values, elite_values])
                idx = torch.topk(values, cfg.elites).indices
                elite_plans, elite_values = samples[idx], values[idx]
                new_mean = elite_plans.mean(0)
                new_std = torch.sqrt(((elite_plans - new_mean) ** 2).mean(0))
                mean = self._clip(cfg.momentum * mean + (1.0 - cfg.momentum) * new_mean)
                std = torch.maximum(cfg.momentum * std + (1.0 - cfg.momentum) * new_std, floor)
            else:  # MPPI keeps its sampling covariance (the path-integral update)
                finite = torch.isfinite(values)
                logits = torch.where(finite, (values - values[top]) / cfg.temperature, -torch.inf)
                weights = torch.softmax(logits, dim=0)
                new_mean = torch.einsum("b,bnm->nm", weights, samples)
                mean = self._clip(cfg.momentum * mean + (1.0 - cfg.momentum) * new_mean)
        final = self._returns(s0, mean.unsqueeze(0))
        evaluations += 1
        if final[0] > best_value:
            best_plan, best_value = mean, final[0]
        return best_plan, best_value, evaluations

    def _refine(self, s0: torch.Tensor, plan: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int] | None:
        """Gradient ascent on ``J`` from ``plan`` (projected onto the box); ``None`` if the model has no gradient.

        Gradients are taken with :func:`torch.autograd.grad` with respect to the plan only, so the parameters
        of learned nets never accumulate ``.grad``.
        """
        cfg = self.config
        base = plan.detach().unsqueeze(0)
        counter = [0]
        if cfg.grad_method == "lbfgs":
            z = base.clone().requires_grad_(True)

            def to_plan() -> torch.Tensor:
                return self._clip(z)
        else:  # Adam on w with the plan base + std0 * w: its steps are in units of the sampling std
            z = torch.zeros_like(base, requires_grad=True)

            def to_plan() -> torch.Tensor:
                return self._clip(base + self._std0 * z)

        def objective() -> torch.Tensor:
            counter[0] += 1
            return -self._returns(s0, to_plan()).sum()

        try:
            with torch.enable_grad():
                loss = objective()
                if not loss.requires_grad:
                    raise RuntimeError("the objective has no gradient with respect to the actions")
                (grad,) = torch.autograd.grad(loss, z)
                if not torch.all(torch.isfinite(grad)):
                    return None  # a diverging rollout: keep the sampled plan (no reason to switch off)
                if cfg.grad_method == "lbfgs":
                    # Stop at the iteration budget, or once the gradient has shrunk by eps or the step (or the change
                    # of the objective) is below eps**2. A looser stop on the objective's change (a few eps |J|)
                    # saves little and costs accuracy in float32: the gradient resolves the optimum better than
                    # the objective's round-off does.
                    eps = torch.finfo(self._dtype).eps
                    opt: torch.optim.Optimizer = torch.optim.LBFGS(
                        [z], lr=1.0, max_iter=cfg.grad_steps, line_search_fn="strong_wolfe",
                        tolerance_grad=float(eps * grad.abs().max()), tolerance_change=eps**2, history_size=20,
                    )
                    first = [loss]

                    def closure() -> torch.Tensor:
                        if first:  # the objective and gradient at the start are already known
                            z.grad = grad
                            return first.pop().detach()
                        value = objective()
                        (g,) = torch.autograd.grad(value, z)
                        z.grad = g
                        return value.detach()

                    opt.step(closure)
                else:
                    opt = torch.optim.Adam([z], lr=cfg.grad_lr)
                    for k in range(cfg.grad_steps):
                        if k > 0:
                            (grad,) = torch.autograd.grad(objective(), z)
                        z.grad = grad
                        for group in opt.param_groups:
                            group["lr"] = cfg.grad_lr * (1.0 - k / cfg.grad_steps)
                        opt.step()
                        with torch.no_grad():  # project w back onto the box
                            z.copy_((self._clip(base + self._std0 * z) - base) / self._std0)
        except Exception as exc:  # noqa: BLE001  (any failure of the backward pass: fall back to sampling)
            self.gradient_error = f"{type(exc).__name__}: {exc}"
            warnings.warn(
                f"LearnedMPC: the model is not differentiable ({self.gradient_error}); gradient refinement is "
                "off, planning by sampling alone (pass grad_steps=0 to silence this)",
                RuntimeWarning,
                stacklevel=3,
            )
            return None
        with torch.no_grad():
            refined = to_plan().detach()[0]
            value = self._returns(s0, refined.unsqueeze(0))[0]
        return refined, value, counter[0] + 1

    # ------------------------------------------------------------------ discrete actions
    def _all_plans(self) -> torch.Tensor:
        """Every plan of the Discrete space, ``(n**N, N)`` int64, in lexicographic order."""
        values = range(self._start, self._start + self._n_actions)
        return torch.tensor(list(itertools.product(values, repeat=self.horizon)), dtype=torch.int64,
                            device=self._device).reshape(-1, self.horizon)

    def _optimise_discrete(self, s0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        if self._enumerate:
            if self._plans_cache is None:
                self._plans_cache = self._all_plans()
            plans = self._plans_cache
            values = self._returns(s0, plans)
            best = int(torch.argmax(values))  # ties: the first in lexicographic order
            return plans[best].clone(), values[best], plans.shape[0]
        cfg = self.config
        n, horizon = self._n_actions, self.horizon
        probs = torch.full((horizon, n), 1.0 / n, dtype=torch.float64, device=self._device)
        best_plan = best_value = None
        evaluations = 0
        cands = self._warm_starts(s0)
        if cands:
            stacked = torch.stack(cands)
            cand_values = self._returns(s0, stacked)
            evaluations += stacked.shape[0]
            idx = int(torch.argmax(cand_values))
            best_plan, best_value = stacked[idx].clone(), cand_values[idx]
            # start from a mixture of the uniform distribution and the best warm start
            probs = 0.5 * probs + 0.5 * torch.nn.functional.one_hot(best_plan - self._start, n).to(probs.dtype)
        elite_plans = elite_values = None
        for _ in range(cfg.iterations):
            draws = torch.multinomial(probs, cfg.samples, replacement=True, generator=self._generator)
            samples = draws.T.contiguous() + self._start  # (samples, N)
            if best_plan is not None:
                samples[0] = best_plan
            values = self._returns(s0, samples)
            evaluations += cfg.samples
            top = int(torch.argmax(values))
            if best_value is None or values[top] > best_value:
                best_plan, best_value = samples[top].clone(), values[top]
            if cfg.keep_elites and elite_plans is not None:
                samples = torch.cat([samples, elite_plans])
                values = torch.cat([values, elite_values])
            idx = torch.topk(values, cfg.elites).indices
            elite_plans, elite_values = samples[idx], values[idx]
            freq = torch.nn.functional.one_hot(elite_plans - self._start, n).to(probs.dtype).mean(0)
            probs = cfg.momentum * probs + (1.0 - cfg.momentum) * freq
        mode = probs.argmax(1) + self._start
        final = self._returns(s0, mode.unsqueeze(0))
        evaluations += 1
        if final[0] > best_value:
            best_plan, best_value = mode, final[0]
        return best_plan, best_value, evaluations

    def __repr__(self) -> str:
        return (
            f"LearnedMPC(horizon={self.horizon}, method={self.method!r}, gamma={self.gamma}, "
            f"samples={self.config.samples}, iterations={self.config.iterations}, "
            f"grad_steps={self.config.grad_steps})"
        )
