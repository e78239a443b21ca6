"""The cost <-> reward bridge (SPEC section 4): quadratic costs as rewards and terminal values, and back.

Classical MPC minimises ``J = sum (x'Gx + u'Eu) + x_N'P x_N`` (equ5/equ6); MPC-RL maximises rewards with a
terminal value (equ7/equ8). The two meet through ``r(s, a) = -(s'Gs + a'Ea)`` and ``V(s) = -s'Ps``.

Every callable returned here is batched: ``s`` of shape ``(n,)`` gives a scalar, ``(B, n)`` gives ``(B,)``.
They accept numpy arrays and, unchanged, torch tensors (the matrices are converted to the tensor's dtype
and device), so a learned-MPC planner can use them directly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mpc_bridge.checks import check_positive_definite, check_symmetric_psd

__all__ = [
    "quadratic_form",
    "reward_from_cost",
    "cost_from_reward",
    "terminal_value_from_P",
    "terminal_cost_from_value",
    "stage_cost",
]


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def quadratic_form(M: np.ndarray, x: Any) -> Any:
    """Batched quadratic form ``x' M x`` over the last axis.

    Parameters
    ----------
    M : numpy.ndarray
        Square matrix of shape ``(n, n)``.
    x : array_like or torch.Tensor
        Vector ``(n,)`` or batch ``(..., n)``.

    Returns
    -------
    float or numpy.ndarray or torch.Tensor
        ``x' M x`` with the last axis contracted: shape ``x.shape[:-1]``.
    """
    if _is_torch(x):
        import torch

        Mt = torch.as_tensor(M, dtype=x.dtype, device=x.device)
        return ((x @ Mt) * x).sum(-1)
    xa = np.asarray(x, dtype=float)
    if xa.shape[-1:] != (M.shape[0],):
        raise ValueError(f"x must have last dimension {M.shape[0]}, got shape {xa.shape}")
    out = np.einsum("...i,ij,...j->...", xa, M, xa)
    return float(out) if out.ndim == 0 else out


def stage_cost(G: Any, E: Any) -> Callable[[Any, Any], Any]:
    """The stage cost ``l(x, u) = x'Gx + u'Eu`` of equ5/equ6 (batched).

    Parameters
    ----------
    G : array_like
        State weight, symmetric positive semidefinite ``(n, n)``.
    E : array_like
        Input weight, symmetric positive definite ``(m, m)``.

    Returns
    -------
    callable
        ``l(x, u)``: ``(n,), (m,)`` -> float, ``(B, n), (B, m)`` -> ``(B,)``.
    """
    G = check_symmetric_psd("G", G)
    E = check_positive_definite("E", E)

    def cost(x: Any, u: Any) -> Any:
        return quadratic_form(G, x) + quadratic_form(E, u)

    return cost


def reward_from_cost(G: Any, E: Any) -> Callable[[Any, Any], Any]:
    """The reward ``r(s, a) = -(s'Gs + a'Ea)`` of a quadratic stage cost (SPEC section 2).

    Parameters
    ----------
    G : array_like
        State weight, symmetric positive semidefinite ``(n, n)``.
    E : array_like
        Input weight, symmetric positive definite ``(m, m)``.

    Returns
    -------
    callable
        ``r(s, a)``, batched over leading axes, numpy or torch.
    """
    cost = stage_cost(G, E)

    def reward(s: Any, a: Any) -> Any:
        return -cost(s, a)

    return reward


def cost_from_reward(reward: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """The stage cost ``l(x, u) = -r(x, u)`` of a reward function (the other way across the bridge).

    Parameters
    ----------
    reward : callable
        ``r(s, a)``.

    Returns
    -------
    callable
        ``l(x, u) = -r(x, u)``.
    """
    if not callable(reward):
        raise ValueError(f"reward must be callable, got {type(reward).__name__}")

    def cost(x: Any, u: Any) -> Any:
        return -reward(x, u)

    return cost


def terminal_value_from_P(P: Any) -> Callable[[Any], Any]:
    """The terminal value ``V(s) = -s'Ps`` of a terminal cost weight ``P``.

    Parameters
    ----------
    P : array_like
        Terminal weight, symmetric positive semidefinite ``(n, n)``.

    Returns
    -------
    callable
        ``V(s)``, batched, numpy or torch.
    """
    P = check_symmetric_psd("P", P)

    def value(s: Any) -> Any:
        return -quadratic_form(P, s)

    return value


def terminal_cost_from_value(value: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """The terminal cost ``V_f(x) = -V(x)`` of a terminal value function.

    Parameters
    ----------
    value : callable
        ``V(s)``.

    Returns
    -------
    callable
        ``V_f(x) = -V(x)``.
    """
    if not callable(value):
        raise ValueError(f"value must be callable, got {type(value).__name__}")

    def cost(x: Any) -> Any:
        return -value(x)

    return cost

