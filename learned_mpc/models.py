"""Learned models of the environment: deterministic MLPs (SPEC section 5, equ17, equ71).

- ``kind="separate"``: a dynamics net ``P_theta(s, a) -> s'`` and a reward net ``R_tau(s, a) -> r`` (equ17).
- ``kind="joint"``: one net ``PR_psi(s, a) -> (s', r)`` with loss ``||s'_hat - s'||^2 + lam ||r_hat - r||^2``
  (equ71).

Both normalise their inputs, predict the state change ``s' - s`` (normalised), and take discrete actions as
one-hot vectors. The losses are computed on normalised outputs (each output divided by its standard
deviation in the replay buffer), so state dimensions and the reward are on one scale. An optional learned
termination head ``(s, a) -> P(s' terminal)`` serves environments with no known termination function.

Precision (:data:`PRECISIONS`): every net keeps fp32 weights. Under ``"bf16-mixed"`` the agents run the
forward and backward passes of their training updates inside :func:`autocast`, where the hidden-to-hidden
products of every :func:`mlp` run in bf16, while its first and last layers (:class:`FP32Linear`) stay in
fp32: values, actions and model predictions leave a net in fp32 (the losses reduce in fp32), and the thin
products of a few-dimensional input, which bf16 makes slower, are left alone.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from mpc_bridge.checks import check_choice, check_positive

__all__ = ["mlp", "adam", "autocast", "FP32Linear", "DynamicsModel", "PRECISIONS"]

_STD_FLOOR = 1e-4

PRECISIONS = ("fp32", "bf16-mixed")
"""Training precisions of the deep agents: ``"fp32"`` everywhere, or bf16 autocast for the update's forward and
backward passes with fp32 weights, optimiser state, output layers, targets and loss reductions."""


def autocast(precision: str, device: Any = "cpu") -> contextlib.AbstractContextManager:
    """The context of a training pass at ``precision``: bf16 autocast on ``device``, or nothing for fp32.

    Parameters
    ----------
    precision : {"fp32", "bf16-mixed"}
        One of :data:`PRECISIONS`.
    device : str or torch.device, default "cpu"
        Device whose autocast to enter (its type is used).
    """
    check_choice("precision", precision, PRECISIONS)
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


class FP32Linear(nn.Linear):
    """The first and last layers of an :func:`mlp`: an ``nn.Linear`` that computes in fp32 even under autocast.

    Outside autocast it is ``nn.Linear`` exactly. Under autocast its input (bf16 after a bf16 layer) is cast
    to fp32 and the product runs in fp32 with the fp32 weights. At the output this keeps a Q value, an action
    or a predicted state change at fp32 resolution (a bf16 Q of -500 would be quantised to steps of 2); at
    the input it keeps the raw observation unrounded, and a product with a few-dimensional input is slower in
    bf16 than in fp32 on CPU (measured: 256x4x400 about 3x slower).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x W^T + b``, in fp32 under autocast.

        Parameters
        ----------
        x : torch.Tensor
            ``(..., in_features)`` input.
        """
        device = x.device.type
        if not torch.is_autocast_enabled(device):
            return F.linear(x, self.weight, self.bias)
        with torch.autocast(device, enabled=False):
            return F.linear(x.float(), self.weight, self.bias)


def mlp(
    in_dim: int,
    hidden: Sequence[int],
    out_dim: int,
    activation: type[nn.Module] = nn.ReLU,
    *,
    generator: torch.Generator | None = None,
) -> nn.Sequential:
    """A multi-layer perceptron ``in_dim -> hidden... -> out_dim`` with ``activation`` between layers.

    Parameters
    ----------
    in_dim : int
        Input size.
    hidden : sequence of int
        Hidden layer sizes; empty gives one linear layer.
    out_dim : int
        Output size.
    activation : type of torch.nn.Module, default torch.nn.ReLU
        Hidden activation (``nn.ReLU`` is applied in place on the layer's fresh output: the same values, one
        allocation and pass less per layer).
    generator : torch.Generator, optional
        Draw the initial weights from this generator instead of the process-wide torch RNG, which is then
        left untouched. The initialisation is torch's own ``nn.Linear`` one (Kaiming-uniform weights, uniform
        biases), in the same order, so a generator seeded with ``s`` gives the same network as
        ``torch.manual_seed(s)`` followed by ``mlp(...)`` without one.

    The first and the last layer are :class:`FP32Linear` (fp32 under autocast; the same parameters and
    state-dict keys as ``nn.Linear``), so under autocast only the hidden-to-hidden products are bf16.
    """
    device = "meta" if generator is not None else None  # on "meta", nn.Linear's own init draws nothing
    layers: list[nn.Module] = []
    last = in_dim
    for i, h in enumerate(hidden):
        # in place: a linear layer's backward does not need its output, and the copy is saved (same values)
        act = nn.ReLU(inplace=True) if activation is nn.ReLU else activation()
        layers += [(FP32Linear if i == 0 else nn.Linear)(last, int(h), device=device), act]
        last = int(h)
    layers.append(FP32Linear(last, out_dim, device=device))
    net = nn.Sequential(*layers)
    if generator is not None:
        net = net.to_empty(device="cpu")
        for layer in net:
            if isinstance(layer, nn.Linear):
                _init_linear(layer, generator)
    return net


def _init_linear(layer: nn.Linear, generator: torch.Generator) -> None:
    # torch.nn.Linear.reset_parameters, with an explicit generator
    nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
    fan_in = layer.weight.shape[1]
    bound = 1 / math.sqrt(fan_in) if fan_in > 0 else 0.0
    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused CPU kernel (one op per step instead of a Python loop over parameters).

    Parameters
    ----------
    params : iterable of torch.nn.Parameter
        Parameters to optimise.
    lr : float
        Learning rate.
    """
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - builds without the fused kernel
        return torch.optim.Adam(params, lr=lr)


class DynamicsModel(nn.Module):
    """Deterministic learned model ``(s, a) -> (s', r)``, separate (equ17) or joint (equ71).

    Parameters
    ----------
    obs_dim : int
        State size.
    action_dim : int
        Action size (continuous) or number of actions (discrete, one-hot encoded).
    discrete : bool
        Whether actions are integer indices.
    kind : {"separate", "joint"}
        Separate ``P_theta`` and ``R_tau`` nets, or one joint ``PR_psi`` net.
    hidden : sequence of int
        Hidden layer sizes of each net.
    lam : float, default 1.0
        Weight of the reward term in the joint loss (equ71); with separate nets it weights the reward net's
        loss, which (disjoint parameters, Adam) barely matters.
    learn_termination : bool, default False
        Add a termination head trained with binary cross-entropy on the real ``terminated`` flags.
    generator : torch.Generator, optional
        Draw the initial weights from this generator (see :func:`mlp`); ``None``: the process-wide torch RNG.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        discrete: bool,
        kind: str = "separate",
        hidden: Sequence[int] = (64, 64),
        lam: float = 1.0,
        learn_termination: bool = False,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        check_choice("kind", kind, ("separate", "joint"))
        check_positive("lam", lam)
        self.obs_dim, self.action_dim, self.discrete, self.kind = int(obs_dim), int(action_dim), bool(discrete), kind
        self.lam = float(lam)
        in_dim = self.obs_dim + self.action_dim
        if kind == "separate":
            self.p_net = mlp(in_dim, hidden, self.obs_dim, generator=generator)
            self.r_net = mlp(in_dim, hidden, 1, generator=generator)
        else:
            self.pr_net = mlp(in_dim, hidden, self.obs_dim + 1, generator=generator)
        self.term_net = mlp(in_dim, hidden, 1, generator=generator) if learn_termination else None
        self.register_buffer("in_mean", torch.zeros(in_dim))
        self.register_buffer("in_std", torch.ones(in_dim))
        self.register_buffer("out_mean", torch.zeros(self.obs_dim + 1))
        self.register_buffer("out_std", torch.ones(self.obs_dim + 1))

    # -- normalisation -------------------------------------------------------------------------------------
    def set_normalization(self, stats: dict) -> None:
        """Set input and output normalisation from :meth:`learned_mpc.buffer.ReplayBuffer.statistics`.

        Parameters
        ----------
        stats : dict
            Means and standard deviations of observations, actions, state changes and rewards.
        """
        def t(x):
            return torch.as_tensor(x, dtype=torch.float32)

        in_mean, in_std = [t(stats["obs_mean"])], [t(stats["obs_std"])]
        if self.discrete:  # one-hot inputs are left as they are
            in_mean.append(torch.zeros(self.action_dim))
            in_std.append(torch.ones(self.action_dim))
        else:
            in_mean.append(t(stats["action_mean"]))
            in_std.append(t(stats["action_std"]))
        self.in_mean.copy_(torch.cat(in_mean))
        self.in_std.copy_(torch.cat(in_std).clamp_min(_STD_FLOOR))
        self.out_mean.copy_(torch.cat([t(stats["delta_mean"]), t(stats["reward_mean"])]))
        self.out_std.copy_(torch.cat([t(stats["delta_std"]), t(stats["reward_std"])]).clamp_min(_STD_FLOOR))

    def _inputs(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        if self.discrete:
            a = F.one_hot(a.reshape(-1).long(), self.action_dim).to(s.dtype)
        return (torch.cat([s, a], dim=-1) - self.in_mean) / self.in_std

    def _raw(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "separate":
            return torch.cat([self.p_net(x), self.r_net(x)], dim=-1)
        return self.pr_net(x)

    # -- prediction ----------------------------------------------------------------------------------------
    def forward(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predict ``(s', r)`` for a batch.

        Parameters
        ----------
        s : torch.Tensor
            ``(B, obs_dim)`` states.
        a : torch.Tensor
            ``(B, action_dim)`` actions, or ``(B,)`` integer actions when discrete.

        Returns
        -------
        next_state : torch.Tensor
            ``(B, obs_dim)``.
        reward : torch.Tensor
            ``(B,)``.
        """
        out = self._raw(self._inputs(s, a)) * self.out_std + self.out_mean
        return s + out[:, : self.obs_dim], out[:, self.obs_dim]

    def dynamics(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``P(s, a) -> s'`` on batched tensors ``(B, n), (B, m) -> (B, n)`` (for the planner)."""
        return self.forward(s, a)[0]

    def reward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``R(s, a) -> r`` on batched tensors ``(B, n), (B, m) -> (B,)`` (for the planner)."""
        return self.forward(s, a)[1]

    def termination_logit(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Logit of ``P(s' terminal | s, a)``, ``(B,)``; needs ``learn_termination=True``."""
        if self.term_net is None:
            raise ValueError("this model has no termination head (learn_termination=False)")
        return self.term_net(self._inputs(s, a))[:, 0]

    # -- losses --------------------------------------------------------------------------------------------
    def normalized_errors(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, obs_dim + 1)`` prediction errors in normalised units (state changes, then reward).

        Parameters
        ----------
        batch : dict of torch.Tensor
            Transitions with ``obs``, ``actions``, ``rewards``, ``next_obs``.
        """
        s, s2 = batch["obs"], batch["next_obs"]
        pred = self._raw(self._inputs(s, batch["actions"]))
        target = (torch.cat([s2 - s, batch["rewards"][:, None]], dim=-1) - self.out_mean) / self.out_std
        return pred - target

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Training loss: batch mean of ``||e_s||^2 + lam e_r^2`` (normalised), plus the termination
        head's cross-entropy when it has one.

        Parameters
        ----------
        batch : dict of torch.Tensor
            Transitions with ``obs``, ``actions``, ``rewards``, ``next_obs``, ``terminated``.
        """
        e = self.normalized_errors(batch).square()
        loss = (e[:, : self.obs_dim].sum(-1) + self.lam * e[:, self.obs_dim]).mean()
        if self.term_net is not None:
            logit = self.termination_logit(batch["obs"], batch["actions"])
            loss = loss + F.binary_cross_entropy_with_logits(logit, batch["terminated"].to(logit.dtype))
        return loss

    @torch.no_grad()
    def validation_error(self, batch: dict[str, torch.Tensor]) -> float:
        """Normalised mean squared error over all outputs (like ``1 - R^2``): the gate's measure.

        Parameters
        ----------
        batch : dict of torch.Tensor
            Held-out transitions.
        """
        return float(self.normalized_errors(batch).square().mean())
